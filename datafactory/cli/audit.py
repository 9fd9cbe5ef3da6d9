"""The commands that check a finished run: audit density|visibility, verify, report."""

from __future__ import annotations

from pathlib import Path

import typer

from datafactory.cli.common import DirArg, LogLevelOpt, SchedulerOpt, WorkersOpt, domain_errors

audit_app = typer.Typer(
    no_args_is_help=True, help="Audits of a finished run (written to DIR/audit/)."
)


def _audit(run_dir: Path, name: str, workers: int | None, scheduler: str | None) -> None:
    """Run the ``name`` audit of a finished run on its executor, with a progress bar on
    stderr, and print its table."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from datafactory.audits import audit_for
    from datafactory.executor import AUDIT_CHUNK, open_executor
    from datafactory.pipeline import FinishedRun
    from datafactory.run import run_audit

    run = FinishedRun(run_dir)
    n = len(run.samples(run.man.audit.density_samples))
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    )
    with bar:
        task = bar.add_task(f"audit {name}", total=n)

        def progress(k: int) -> None:
            bar.advance(task, k)

        with open_executor(
            workers, scheduler, -(-n // AUDIT_CHUNK), run.man.render.threads
        ) as executor:
            summary = run_audit(run_dir, name, executor, progress)
    typer.echo(audit_for(name).table(summary))


@audit_app.command("density")
@domain_errors
def audit_density_cmd(
    run_dir: DirArg,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Dense (a k = 9 grid side: K = 81 candidates, argmax) versus sparse (k = 3: K = 9,
    N^2-weighted) labels, beside the paper's table."""
    _audit(run_dir, "density", workers, scheduler)


@audit_app.command("visibility")
@domain_errors
def audit_visibility_cmd(
    run_dir: DirArg,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Paint-based unseen masks versus exact visibility: IoU, label error, disagreements."""
    _audit(run_dir, "visibility", workers, scheduler)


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


@domain_errors
def report(run_dir: DirArg) -> None:
    """Write DIR/report/index.html: mosaics, label statistics, timings, the audits."""
    from datafactory.report import write_report

    typer.echo(f"wrote {write_report(run_dir)}")


def register(app: typer.Typer) -> None:
    app.add_typer(audit_app, name="audit")
    for fn in (verify, report):
        app.command()(fn)
