"""`datafactory bench`: the benchmark (see :mod:`datafactory.benchmarks.bench`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from datafactory.cli.common import LogLevelOpt, domain_errors


@domain_errors
def bench(
    manifest: Annotated[
        Path | None, typer.Argument(help="Optional manifest whose \\[scenes] replace the defaults.")
    ] = None,
    json_path: Annotated[Path, typer.Option("--json", help="Where to write the figures.")] = Path(
        "out/bench/bench.json"
    ),
    repeats: Annotated[int, typer.Option(min=1, help="Repeats; every figure is their median.")] = 3,
    stage_samples: Annotated[
        int, typer.Option(min=1, help="Captures the per-stage costs are timed on.")
    ] = 8,
    adaptive_samples: Annotated[
        int,
        typer.Option(
            min=1,
            help="Captures (spread over the shards' scenes) the adaptive geometric labels are checked on.",
        ),
    ] = 32,
    backend: Annotated[
        list[str] | None,
        typer.Option(
            "--backend",
            help="A render backend to measure (repeat the option for several); default: all of them.",
        ),
    ] = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Benchmark: 64 samples, K=9, 224x224; cost per stage, samples/s with 1 and 2 workers, memory."""
    from datafactory.benchmarks.bench import main as bench_main
    from datafactory.errors import ManifestError
    from datafactory.render import BACKENDS

    unknown = sorted(set(backend or ()) - set(BACKENDS))
    if unknown:
        raise ManifestError(
            f"--backend {unknown[0]!r} is not a backend; choose from {', '.join(sorted(BACKENDS))}"
        )
    bench_main(manifest, json_path, repeats, stage_samples, adaptive_samples, tuple(backend or ()))


def register(app: typer.Typer) -> None:
    app.command()(bench)
