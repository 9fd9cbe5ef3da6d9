"""`datafactory run`: the driver. Resolves what is left to do, maps it, indexes the result."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from datafactory.errors import ManifestError
from datafactory.io.atomic import remove_stale_tmp, write_json
from datafactory.io.lock import RunLock
from datafactory.io.outdir import RUN_STATE, check_out, wipe
from datafactory.io.shard import read_manifest, shard_paths
from datafactory.manifest import Manifest
from datafactory.pipeline import (
    RunPlan,
    make_plan,
    prepare_scenes,
    shard_is_complete,
    write_dataset_index,
)


def check_out_dir(man: Manifest, out: Path, force: bool) -> None:
    """Refuse to mix two manifests in one OUT (unless --force, which starts over)."""
    state = out / RUN_STATE
    rec = read_manifest(state)
    if rec is None:
        return
    if rec.get("manifest_hash") != man.hash():
        if not force:
            raise ManifestError(
                f"{out}: was made from another manifest (hash {rec.get('manifest_hash', '?')[:12]}, "
                f"this one is {man.hash()[:12]}); use another --out, or --force to regenerate it"
            )


def write_run_state(man: Manifest, out: Path) -> None:
    """``OUT/run.json``: what marks OUT as datafactory's, and which manifest it is for."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / RUN_STATE, {"manifest_hash": man.hash(), "manifest": man.resolved()})


def plan_run(man: Manifest, out: Path, force: bool = False, render_threads: int = 0,
             scene_progress: Callable[[int], None] | None = None) -> RunPlan:
    """Prepare OUT (scenes, run state) and return the plan. Caller holds the lock
    and has called :func:`check_out` before taking it."""
    check_out_dir(man, out, force)
    if force and (out / RUN_STATE).is_file():
        wipe(out)
    out.mkdir(parents=True, exist_ok=True)
    # The run state first: from here on OUT is recognised as datafactory's, so a run
    # killed while it builds the scenes resumes instead of being refused.
    write_run_state(man, out)
    scene_files = prepare_scenes(man, out, scene_progress)
    plan = make_plan(man, out, scene_files, render_threads)
    (out / "shards").mkdir(exist_ok=True)
    remove_stale_tmp(out / "shards")
    return plan


def pending_shards(plan: RunPlan) -> list[int]:
    return [i for i in range(plan.manifest.run.shards) if not shard_is_complete(plan, i)]


def finished_records(plan: RunPlan) -> list[dict]:
    recs = []
    for i in range(plan.manifest.run.shards):
        rec = read_manifest(shard_paths(plan.shards_dir, i)[1])
        if rec is not None and rec.get("manifest_hash") == plan.manifest_hash:
            recs.append(rec)
    return recs


def run_dataset(man: Manifest, out: Path, workers: int | None = 0, force: bool = False,
                scheduler: str | None = None, progress_factory=None) -> dict:  # noqa: ANN001
    """Make every missing shard of ``man`` into ``out`` and write ``dataset.json``.

    Returns a summary dict: shards made, skipped, samples, the index path.
    """
    from datafactory.progress import RunProgress

    out = Path(out)
    check_out(out, force)  # before the lock, which would create OUT
    with RunLock(out):
        check_out_dir(man, out, force)  # refuse before any progress bar is drawn: one line
        prog = (progress_factory or RunProgress)(man)
        with prog:
            plan = plan_run(man, out, force, render_threads=0, scene_progress=prog.scene_done)
            todo = pending_shards(plan)
            skipped = man.run.shards - len(todo)
            prog.start_shards(total_samples=man.run.samples,
                              already=man.run.samples - sum(man.run.samples_in_shard(i) for i in todo))
            audits = man.labels.enabled and man.audit.density_samples > 0
            n_audit = min(man.audit.density_samples, man.run.samples) if audits else 0
            in_process = workers == 0 and scheduler is None
            with contextlib.ExitStack() as stack:
                client = None
                if not in_process and (todo or n_audit):
                    from datafactory.executor import cluster_client
                    from datafactory.stages.audit import AUDIT_CHUNK

                    # one cluster for the shards and then the audits
                    client = stack.enter_context(cluster_client(
                        workers, scheduler, n_tasks=max(len(todo), -(-n_audit // AUDIT_CHUNK))))
                if in_process:
                    from datafactory.executor import run_in_process

                    run_in_process(plan, todo, progress=prog.samples_done)
                elif todo:
                    from datafactory.executor import run_distributed

                    run_distributed(replace(plan, render_threads=1), todo, progress=prog.samples_done,
                                    client=client)
                records = finished_records(plan)
                index = write_dataset_index(plan, records)
                report = None
                if audits:
                    from datafactory.stages.audit import run_audits

                    mapper = None
                    if client is not None:
                        from datafactory.executor import client_mapper

                        mapper = client_mapper(client)
                    prog.start_audits(total=2 * n_audit)
                    run_audits(out, progress=prog.audit_done, mapper=mapper)
            if man.labels.enabled:
                from datafactory.report import write_report

                report = write_report(out)
    return {"made": len(todo), "skipped": skipped, "samples": sum(r["samples"] for r in records),
            "index": str(index), "report": str(report) if report else None, "plan": plan}
