"""The `datafactory` command line. User mistakes become one line and exit code 2."""

from __future__ import annotations

import contextlib
import functools
import sys
from pathlib import Path
from typing import Annotated

import typer

from datafactory.errors import DatafactoryError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="A reproducible dataset factory for learned drone exploration (GoToNet labels).")

ManifestArg = Annotated[Path, typer.Argument(help="Run manifest (TOML).")]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="Output directory (default: out/<run name>).")]


def _fail(msg: str, code: int = 2) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def domain_errors(fn):  # noqa: ANN001, ANN201
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):  # noqa: ANN202
        try:
            return fn(*args, **kwargs)
        except DatafactoryError as exc:
            _fail(str(exc))
        except KeyboardInterrupt:
            typer.echo("interrupted: finished shards are kept; run the same command again to resume",
                       err=True)
            raise typer.Exit(130) from None

    return wrapper


def _load(manifest: Path):  # noqa: ANN202
    from datafactory.manifest import load_manifest

    return load_manifest(manifest)


def _out(man, out: Path | None) -> Path:  # noqa: ANN001
    return out if out is not None else Path("out") / man.run.name


@app.command()
@domain_errors
def validate(manifest: ManifestArg) -> None:
    """Check a manifest; print its hash and size. Writes nothing."""
    man = _load(manifest)
    typer.echo(f"{manifest}: ok (hash {man.hash()[:12]}, {man.run.shards} shards x "
               f"{man.run.samples_per_shard} samples)")


@app.command()
@domain_errors
def scenes(manifest: ManifestArg, out: OutOpt = None) -> None:
    """Stage 1a: build (or import) every scene of the run into OUT/scenes/."""
    from datafactory.progress import RunProgress
    from datafactory.run import plan_run

    man = _load(manifest)
    from datafactory.io.lock import RunLock
    from datafactory.io.outdir import check_out

    o = _out(man, out)
    check_out(o)
    with RunLock(o), RunProgress(man) as prog:
        plan = plan_run(man, o, scene_progress=prog.scene_done)
    typer.echo(f"{len(plan.scene_files)} scenes in {o / 'scenes'}")


@app.command()
@domain_errors
def capture(
    manifest: ManifestArg,
    out: OutOpt = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes; 0 = in-process, default = one per core.")] = None,
    force: Annotated[bool, typer.Option(help="Regenerate everything.")] = False,
) -> None:
    """Stages 1-2: scenes, collision-free poses and RGB-D captures, without labels."""
    from datafactory.run import run_dataset

    man = _load(manifest)
    man = man.model_copy(update={"labels": man.labels.model_copy(update={"enabled": False})})
    res = run_dataset(man, _out(man, out), workers=workers, force=force)
    typer.echo(f"{res['samples']} samples ({res['made']} shards made, {res['skipped']} kept) -> {res['index']}")


@app.command()
@domain_errors
def run(
    manifest: ManifestArg,
    out: OutOpt = None,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes of a local Dask cluster (default: one per core); 0 = in-process.",
        show_default=False)] = None,
    scheduler: Annotated[str | None, typer.Option(envvar="DASK_SCHEDULER_ADDRESS",
                                                  help="Use an existing Dask scheduler, e.g. tcp://HOST:8786.")] = None,
    force: Annotated[bool, typer.Option(help="Regenerate everything, even if OUT was made from another manifest.")] = False,
) -> None:
    """Every stage, shard by shard: scenes, poses, RGB-D, labels; then the index."""
    from datafactory.run import run_dataset

    man = _load(manifest)
    try:
        import distributed  # noqa: F401
    except ImportError:
        workers = 0 if workers is None else workers
    res = run_dataset(man, _out(man, out), workers=workers, force=force, scheduler=scheduler)
    typer.echo(f"{res['samples']} samples ({res['made']} shards made, {res['skipped']} kept) -> {res['index']}")
    if res["report"]:
        typer.echo(f"QA report: {res['report']}")


@app.command()
@domain_errors
def label(run_dir: Annotated[Path, typer.Argument(help="A run's output directory (has run.json).")]) -> None:
    """Stages 3-7: (re)compute the Goto/Lookat labels of every complete shard in DIR."""
    import json

    import numpy as np
    from rich import progress as rp

    from datafactory.errors import ShardError
    from datafactory.io.lock import RunLock
    from datafactory.io.shard import open_shard, read_manifest, shard_paths, write_shard
    from datafactory.manifest import parse_manifest
    from datafactory.pipeline import make_plan, renderer_for, shard_is_complete
    from datafactory.stages.capture import Capture
    from datafactory.stages.label import label_capture

    state = read_manifest(run_dir / "run.json")
    if state is None:
        raise ShardError(f"{run_dir}: no run.json; label a directory written by `datafactory run` or `capture`")
    man = parse_manifest(state["manifest"], f"{run_dir / 'run.json'} [manifest]")
    index = run_dir / "dataset.json"
    if not index.is_file():
        raise ShardError(f"{run_dir}: no dataset.json (the run has not finished); run it again first")
    scenes = json.loads(index.read_text())["scenes"]
    plan = make_plan(man, run_dir, tuple(scenes[k] for k in sorted(scenes, key=int)))
    with RunLock(run_dir):
        done = [i for i in range(man.run.shards) if shard_is_complete(plan, i)]
        total = sum(man.run.samples_in_shard(i) for i in done)
        with rp.Progress(rp.TextColumn("{task.description}"), rp.BarColumn(), rp.MofNCompleteColumn(),
                         rp.TimeRemainingColumn(), transient=False) as bar:
            task = bar.add_task(f"labels ({len(done)} shards)", total=total)
            for sid in done:
                group = open_shard(plan.shards_dir, sid)
                arrays = {k: np.asarray(group[k][...]) for k in group.array_keys()}
                cap = Capture(arrays["rgb"], arrays["depth"], arrays["pose"])
                renderer = renderer_for(plan, int(arrays["scene_id"][0]))
                lab, stats = label_capture(renderer, plan.intrinsics, cap, man, sid,
                                           progress=lambda n: bar.advance(task, n))
                arrays.update(lab)
                rec = read_manifest(shard_paths(plan.shards_dir, sid)[1]) or {}
                meta = {k: v for k, v in rec.items() if k not in ("format", "shard_id", "path", "arrays")}
                meta["counts"] = {**meta.get("counts", {}), **stats}
                meta["stages"] = sorted({*meta.get("stages", ["capture"]), "label"})
                write_shard(plan.shards_dir, sid, arrays, meta)
    typer.echo(f"labelled {total} samples in {len(done)} shards of {run_dir}")


DirArg = Annotated[Path, typer.Argument(help="A finished run's output directory (has dataset.json).")]
audit_app = typer.Typer(no_args_is_help=True, help="Audits of a finished run (written to DIR/audit/).")
app.add_typer(audit_app, name="audit")


AuditWorkers = Annotated[int | None, typer.Option(
    help="Worker processes of a local Dask cluster (default: one per core); 0 = in-process.",
    show_default=False)]
AuditScheduler = Annotated[str | None, typer.Option(envvar="DASK_SCHEDULER_ADDRESS",
                                                    help="Use an existing Dask scheduler, e.g. tcp://HOST:8786.")]


@contextlib.contextmanager
def _audit_session(run_dir: Path, what: str, workers: int | None, scheduler: str | None):  # noqa: ANN202
    """(progress, mapper) for an audit command: a bar on stderr, and the cluster's mapper
    (None in-process)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from datafactory.stages.audit import AUDIT_CHUNK, AuditContext

    ctx = AuditContext(run_dir)
    n = len(ctx.samples(ctx.man.audit.density_samples))
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   console=Console(stderr=True))
    with bar:
        task = bar.add_task(f"audit {what}", total=n)

        def progress(k: int) -> None:
            bar.advance(task, k)

        if (workers == 0 and scheduler is None) or n == 0:
            yield progress, None
            return
        from datafactory.executor import client_mapper, cluster_client

        with cluster_client(workers, scheduler, n_tasks=-(-n // AUDIT_CHUNK)) as client:
            yield progress, client_mapper(client)


@audit_app.command("density")
@domain_errors
def audit_density_cmd(run_dir: DirArg, workers: AuditWorkers = None, scheduler: AuditScheduler = None) -> None:
    """Dense (k=9, argmax) versus sparse (k=3, weighted) labels, beside the paper's table."""
    from datafactory.stages.audit import audit_density, density_table

    with _audit_session(run_dir, "density", workers, scheduler) as (progress, mapper):
        summary = audit_density(run_dir, progress, mapper)
    typer.echo(density_table(summary))


@audit_app.command("visibility")
@domain_errors
def audit_visibility_cmd(run_dir: DirArg, workers: AuditWorkers = None, scheduler: AuditScheduler = None) -> None:
    """Paint-based unseen masks versus exact visibility: IoU, label error, disagreements."""
    from datafactory.stages.audit import audit_visibility, visibility_table

    with _audit_session(run_dir, "visibility", workers, scheduler) as (progress, mapper):
        summary = audit_visibility(run_dir, progress=progress, mapper=mapper)
    typer.echo(visibility_table(summary))


@app.command()
@domain_errors
def verify(run_dir: DirArg) -> None:
    """Check every shard: checksums, schema, value ranges, labels against their counts."""
    from datafactory.verify import verify_dataset

    reports = verify_dataset(run_dir)
    bad = [r for r in reports if not r.ok]
    for r in bad:
        typer.echo(f"{r.name}: BAD")
        for p in r.problems:
            typer.echo(f"  {p}")
    typer.echo(f"{len(reports) - len(bad)} of {len(reports)} shards good in {run_dir}")
    if bad:
        raise typer.Exit(1)


@app.command()
@domain_errors
def report(run_dir: DirArg) -> None:
    """Write DIR/report/index.html: mosaics, label statistics, timings, the audits."""
    from datafactory.report import write_report

    typer.echo(f"wrote {write_report(run_dir)}")


@app.command()
@domain_errors
def bench(
    manifest: Annotated[Path | None, typer.Argument(help="Optional manifest whose [scenes] replace the defaults.")] = None,
    json_path: Annotated[Path, typer.Option("--json", help="Where to write the figures.")] = Path("out/bench/bench.json"),
    repeats: Annotated[int, typer.Option(min=1, help="Repeats; every figure is their median.")] = 3,
    stage_samples: Annotated[int, typer.Option(min=1, help="Captures the per-stage costs are timed on.")] = 8,
    adaptive_samples: Annotated[int, typer.Option(
        min=1, help="Captures (spread over the shards' scenes) the adaptive geometric labels are checked on.")] = 32,
) -> None:
    """Benchmark: 64 samples, K=9, 224x224; cost per stage, samples/s with 1 and 2 workers, memory."""
    from datafactory.benchmarks.bench import main as bench_main

    bench_main(manifest, json_path, repeats, stage_samples, adaptive_samples)


from datafactory import cli_stages  # noqa: E402, F401 - registers the per-stage commands


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
