"""`datafactory export DIR --to FORMAT`: a finished run as WebDataset, Parquet or Kubric files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from datafactory.cli.common import DirArg, domain_errors
from datafactory.io.location import as_location


@domain_errors
def export(
    run_dir: DirArg,
    to: Annotated[
        str,
        typer.Option(
            "--to",
            help="Format: webdataset (tar shards), parquet (Hugging Face datasets, images "
            "as Image features) or kubric (a folder per sample: PNGs, 16-bit depth in mm, "
            "metadata.json).",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Where to write (a folder or a URL such as s3://bucket/x); default "
            "DIR/export/FORMAT.",
            parser=as_location,
        ),
    ] = None,
) -> None:
    """Export every shard of a finished run, shard by shard. Each shard's files are
    written atomically and then its marker (.done/), so a killed export resumes where
    it stopped; export.json is written last."""
    from rich import progress as rp
    from rich.console import Console

    from datafactory.export import export_run, get_exporter

    exporter = get_exporter(to)  # a bad --to: one line before anything is read
    from datafactory.io.rundir import RunDir

    rd = RunDir.at(run_dir)
    total = int(rd.read_index()["samples"]) if rd.is_finished() else 0
    with rp.Progress(
        rp.TextColumn("{task.description}"),
        rp.BarColumn(),
        rp.MofNCompleteColumn(),
        rp.TimeElapsedColumn(),
        rp.TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    ) as bar:
        task = bar.add_task(f"export {to}", total=total)
        res = export_run(run_dir, exporter, out, progress=lambda n: bar.advance(task, n))
    typer.echo(
        f"{res['samples']} samples of {res['shards']} shards as {to} "
        f"({res['made']} shards written, {res['shards'] - res['made']} kept) -> {res['out']}"
    )


def register(app: typer.Typer) -> None:
    app.command()(export)
