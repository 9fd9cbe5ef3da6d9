"""`datafactory run`: the driver. Resolves what is left to do, maps it, indexes the result."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from datafactory.audits import AUDITS, AuditConfig, audit_for
from datafactory.errors import ManifestError, ShardError
from datafactory.executor import Executor, Progress
from datafactory.io.atomic import remove_stale_tmp
from datafactory.io.location import Location
from datafactory.io.lock import RunLock
from datafactory.io.outdir import check_out, wipe
from datafactory.io.rundir import RunDir
from datafactory.io.shard import read_manifest
from datafactory.manifest import Manifest
from datafactory.pipeline import (
    FinishedRun,
    RunPlan,
    check_pose_file,
    check_scene_files,
    make_plan,
    make_shard,
    open_run_cached,
    prepare_scenes,
    shard_is_complete,
    write_dataset_index,
)


def check_out_dir(
    man: Manifest, out: RunDir | Location, force: bool, man_hash: str | None = None
) -> None:
    """Refuse to mix two manifests in one OUT (unless --force, which starts over);
    ``man_hash``: ``man.hash()``, when the caller has it."""
    rec = RunDir.at(out).read_state()
    if rec is None:
        return
    man_hash = man.hash() if man_hash is None else man_hash
    if rec.get("manifest_hash") != man_hash:
        if not force:
            diff = manifest_differences(rec.get("manifest") or {}, man.resolved())
            said = f"; settings that differ: {', '.join(diff[:3])}" if diff else ""
            more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
            raise ManifestError(
                f"{out}: was made from another manifest (hash {rec.get('manifest_hash', '?')[:12]}, "
                f"this one is {man_hash[:12]}){said}{more}; use another --out, or --force "
                "to regenerate it"
            )


def manifest_differences(made: dict, this: dict, prefix: str = "") -> list[str]:
    """``section.key: <made> (that OUT) -> <this>`` for every setting two resolved manifests
    give differently (a setting one of them lacks shows as ``unset``)."""
    out = []
    for key in sorted(set(made) | set(this)):
        a, b = made.get(key, "unset"), this.get(key, "unset")
        name = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += manifest_differences(a, b, f"{name}.")
        elif a != b:
            out.append(f"{name}: {a!r} (that OUT) -> {b!r}")
    return out


def write_run_state(man: Manifest, out: RunDir | Location, man_hash: str | None = None) -> None:
    """The run state: what marks OUT as datafactory's, and which manifest it is for."""
    man_hash = man.hash() if man_hash is None else man_hash
    RunDir.at(out).write_state({"manifest_hash": man_hash, "manifest": man.resolved()})


WORKER_BASE_BYTES = 350 * 2**20
"""A worker's memory before its shard's arrays: the libraries, a scene's BVH, the labels'
ray batches (BENCHMARKS.md measured 410-419 MiB peak per worker with 12-sample shards)."""


def estimate_memory(man: Manifest) -> int:
    """Bytes one worker needs for one shard: its arrays held twice (in memory and while
    they are encoded) on top of :data:`WORKER_BASE_BYTES`."""
    c, lab = man.camera, man.labels
    px = c.width * c.height
    k = lab.grid[0] * lab.grid[1]
    per_sample = 7 * px + 128 + 16 * k  # rgb, depth, pose; counts, centroids, validity
    if lab.store_candidate_rgb:
        per_sample += 3 * px * k
    return WORKER_BASE_BYTES + 2 * man.run.samples_per_shard * per_sample


def check_memory(man: Manifest, workers: int) -> None:
    """Refuse a run whose shards cannot fit in this machine's available memory."""
    import psutil

    need, avail = estimate_memory(man) * max(1, workers), psutil.virtual_memory().available
    if need > avail:
        gib = 2.0**30
        raise ManifestError(
            f"[run].samples_per_shard = {man.run.samples_per_shard}: {max(1, workers)} worker(s) "
            f"need about {need / gib:.1f} GiB ({estimate_memory(man) / gib:.2f} GiB each), "
            f"more than the {avail / gib:.1f} GiB available; use smaller shards or fewer --workers"
        )


def plan_run(
    man: Manifest,
    out: RunDir | Location,
    force: bool = False,
    render_threads: int = 0,
    scene_progress: Callable[[int], None] | None = None,
) -> RunPlan:
    """Check OUT against ``man`` (:func:`check_out_dir`), prepare it (scenes, run state)
    and return the plan. Caller holds the lock and has called :func:`check_out` before
    taking it."""
    man_hash = man.hash()
    check_pose_file(man)
    check_out_dir(man, out, force, man_hash)
    return _prepare(man, man_hash, RunDir.at(out), force, render_threads, scene_progress)


def _prepare(
    man: Manifest,
    man_hash: str,
    out: RunDir,
    force: bool,
    render_threads: int = 0,
    scene_progress: Callable[[int], None] | None = None,
    built: dict | None = None,
) -> RunPlan:
    """:func:`plan_run` once OUT was checked (``built``: scenes already built)."""
    if force and out.state_path.is_file():
        wipe(out.root)
    out.root.mkdir(parents=True, exist_ok=True)
    for folder in (out.root, out.root / "report", out.audit_dir):  # half-written by a kill
        remove_stale_tmp(folder)
    # The run state first: from here on OUT is recognised as datafactory's, so a run
    # killed while it builds the scenes resumes instead of being refused.
    write_run_state(man, out, man_hash)
    scene_files = prepare_scenes(man, out, scene_progress, built)
    plan = make_plan(man, out, scene_files, render_threads, man_hash)
    out.shards_dir.mkdir(exist_ok=True)
    remove_stale_tmp(out.shards_dir)
    return plan


def pending_shards(plan: RunPlan) -> list[int]:
    return [i for i in range(plan.manifest.run.shards) if not shard_is_complete(plan, i)]


def finished_records(plan: RunPlan, exclude: set[int] | frozenset[int] = frozenset()) -> list[dict]:
    """The manifest records of this run's shards (``exclude``: ids not to list)."""
    recs = []
    for i in range(plan.manifest.run.shards):
        if i in exclude:
            continue
        try:
            rec = read_manifest(plan.run_dir.shard_paths(i)[1])
        except ShardError:  # garbled: not finished (a rerun makes it again)
            continue
        if rec is not None and rec.get("manifest_hash") == plan.manifest_hash:
            recs.append(rec)
    return recs


def run_dataset(
    man: Manifest,
    out: RunDir | Location | str,
    workers: int | None = 0,
    force: bool = False,
    scheduler: str | None = None,
    progress_factory=None,
) -> dict:
    """Make every missing shard of ``man`` into ``out`` and write its index.

    ``workers`` and ``scheduler`` choose the executor (:func:`executor.open_executor`):
    one for the shards and then the audits. Returns a summary dict: shards made,
    skipped, samples, the index path.
    """
    from datafactory.executor import AUDIT_CHUNK, open_executor
    from datafactory.progress import RunProgress
    from datafactory.render import prepare_backend

    out = RunDir.at(out)
    check_out(out.root, force)  # before the lock, which would create OUT
    check_pose_file(man)
    # a bad scene file: refused before any write (and not built again below)
    built = check_scene_files(man, None if force else out)
    if scheduler is None:  # a cluster's workers are on other machines
        from datafactory.executor.dask import default_workers

        check_memory(man, default_workers() if workers is None else max(1, workers))
    man_hash = man.hash()
    with RunLock(out.root):
        check_out_dir(man, out, force, man_hash)  # before any progress bar is drawn: one line
        prog = (progress_factory or RunProgress)(man)
        with prog:
            plan = _prepare(man, man_hash, out, force, 0, prog.scene_done, built)
            todo = pending_shards(plan)
            skipped = man.run.shards - len(todo)
            if todo and out.is_finished():
                # An index of an earlier run may list a shard about to be made again: while
                # it is, the index lists only the shards that are complete.
                write_dataset_index(plan, finished_records(plan, exclude=set(todo)))
            prog.start_shards(
                total_samples=man.run.samples,
                already=man.run.samples - sum(man.run.samples_in_shard(i) for i in todo),
            )
            audits = man.labels.enabled and man.audit.density_samples > 0
            n_audit = min(man.audit.density_samples, man.run.samples) if audits else 0
            n_tasks = max(len(todo), -(-n_audit // AUDIT_CHUNK))
            if n_tasks:
                prepare_backend(man.render.backend)  # compiled once here, not per worker
            with open_executor(workers, scheduler, n_tasks, man.render.threads) as executor:
                plan = replace(plan, render_threads=executor.render_threads)
                executor.map_shards(plan, todo, make_shard, progress=prog.samples_done)
                records = finished_records(plan)
                index = write_dataset_index(plan, records)
                report = None
                if audits:
                    prog.start_audits(total=len(AUDITS) * n_audit)
                    run_audits(out, executor, progress=prog.audit_done)
            if man.labels.enabled:
                from datafactory.report import write_report

                report = write_report(out.root)
    return {
        "made": len(todo),
        "skipped": skipped,
        "samples": sum(r["samples"] for r in records),
        "index": str(index),
        "report": str(report) if report else None,
        "plan": plan,
    }


# -- audits: read the run, map its samples over the executor in chunks, write the result --


def audit_task(root: RunDir, name: str, idx: tuple[int, ...], render_threads: int) -> list[dict]:
    """One audit task: the ``name`` audit's rows of samples ``idx`` (the run is opened once
    per process)."""
    run = open_run_cached(root, render_threads)
    audit, cfg = audit_for(name), AuditConfig.of(run.man)
    rows = []
    for i in idx:
        scene_id, depth, pose = run.capture(int(i))
        rows.append(audit.sample(run.renderer(scene_id), run.intr, depth, pose, cfg))
    return rows


def run_audit(
    root: RunDir | Location | str, name: str, executor: Executor, progress: Progress | None = None
) -> dict:
    """The ``name`` audit (a key of :data:`datafactory.audits.AUDITS`) of a finished run over
    its first ``[audit] density_samples`` samples; writes ``audit/NAME.{npz,json}`` and
    returns the summary. The rows come back in sample order whatever the executor, so the
    files are the same."""
    run = FinishedRun(root, executor.render_threads)
    idx = run.samples(run.man.audit.density_samples)
    per = max(1, executor.chunk(len(idx)))
    chunks = [tuple(idx[j : j + per]) for j in range(0, len(idx), per)]
    where = run.run_dir.absolute()  # workers elsewhere resolve a relative path on their own
    parts = executor.map(
        audit_task,
        [(where, name, c, executor.render_threads) for c in chunks],
        [len(c) for c in chunks],
        progress,
        f"audit-{name}",
    )
    arrays, summary = audit_for(name).summarise(
        [r for part in parts for r in part], idx, run.intr, AuditConfig.of(run.man)
    )
    run.write_audit(name, arrays, summary)
    return summary


def run_audits(
    root: RunDir | Location | str, executor: Executor, progress: Progress | None = None
) -> dict:
    """Every audit of a finished run (what ``run`` does at its end); {} without labels."""
    if not FinishedRun(root).man.labels.enabled:
        return {}
    return {name: run_audit(root, name, executor, progress) for name in AUDITS}
