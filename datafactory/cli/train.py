"""``datafactory train``: fit GoToNet to a finished run (needs the ``train`` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from datafactory.cli.common import DirArg, domain_errors
from datafactory.config.train import SizeName
from datafactory.train.settings import train_config

__all__ = ["register", "train_config"]


def _require_torch() -> None:
    import importlib.util

    from datafactory.errors import DatafactoryError

    if importlib.util.find_spec("torch") is None:
        raise DatafactoryError(
            "datafactory train needs PyTorch, which is not installed: "
            "pip install -e '.[train]' (torch==2.14.1 and torchvision==0.29.1)"
        )


@domain_errors
def train(
    run_dir: DirArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Training output folder.")],
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="A manifest whose \\[train] section to use (default: the run's own manifest's).",
        ),
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Override \\[train] epochs.")] = None,
    size: Annotated[SizeName | None, typer.Option(help="Override \\[train] size.")] = None,
    stages: Annotated[
        Literal["depth", "pixel", "both", "end-to-end"] | None,
        typer.Option(help="Override \\[train] stages."),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--no-resume", help="Continue the run in --out from its last checkpoint."
        ),
    ] = False,
) -> None:
    """Train GoToNet (depth net, pixel net, both, or both end to end) on RUN_DIR; writes
    OUT/metrics.json, OUT/model.pt, OUT/checkpoints/last.pt and OUT/qa/index.html. Each
    epoch's line sets the validation RMSE beside the image-blind baselines."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cfg = train_config(run_dir, config, epochs, size, stages)
    _require_torch()
    from datafactory.train.fit import StepInfo
    from datafactory.train.metrics import PAPER_RMSE_224PX
    from datafactory.train.trainer import train as run_training

    console = Console(stderr=True)
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[loss]}"),
        console=console,
    )
    tasks: dict[int, object] = {}

    def progress(s: StepInfo) -> None:
        if s.epoch not in tasks:
            tasks[s.epoch] = bar.add_task(f"epoch {s.epoch}/{s.epochs}", total=s.steps, loss="")
        loss = " ".join(
            f"{k} {v:.4f}"
            for k, v in (("depth", s.depth_loss), ("pixel", s.pixel_loss))
            if v is not None
        )
        bar.update(tasks[s.epoch], completed=s.step, loss=loss)  # type: ignore[arg-type]

    try:
        with bar:
            metrics = run_training(
                run_dir, out, cfg, resume=resume, progress=progress, log=bar.console.print
            )
    except KeyboardInterrupt:
        typer.echo(
            f"interrupted: {out / 'checkpoints' / 'last.pt'} holds the last finished epoch; "
            "run the same command with --resume to continue",
            err=True,
        )
        raise typer.Exit(130) from None
    f = metrics["final"]
    b = metrics["baselines"]
    blind = metrics["best_blind_rmse_px"]
    for src in ("gt", "pred"):
        if f"rmse_px_{src}_depth" in f:
            rmse = f[f"rmse_px_{src}_depth"]
            typer.echo(
                f"validation RMSE ({'ground-truth' if src == 'gt' else 'predicted'} depth): "
                f"Goto {f[f'goto_rmse_px_{src}_depth']:.2f} px, Lookat "
                f"{f[f'lookat_rmse_px_{src}_depth']:.2f} px, all {rmse:.2f} px "
                f"({f[f'rmse_224px_{src}_depth']:.2f} in pixels of 224 x 224; "
                f"paper: {PAPER_RMSE_224PX} px on 224 x 224)"
            )
            if f"rmse_px_{src}_depth_single" in f:
                typer.echo(
                    f"  averaged with the mirrored image's answer ([train] test_flip); a "
                    f"single pass: {f[f'rmse_px_{src}_depth_single']:.2f} px "
                    f"({f[f'rmse_224px_{src}_depth_single']:.2f} in pixels of 224 x 224)"
                )
            typer.echo(
                f"  blind baselines: image centre {b['centre_rmse_px']:.2f} px, mean label "
                f"{b['mean_label_rmse_px']:.2f} px: "
                + (
                    f"the model is NO BETTER than a blind guess ({rmse:.2f} >= {blind:.2f} px)"
                    if rmse >= blind
                    else f"the model beats the best of them by {blind - rmse:.2f} px"
                )
            )
            p, r = f.get(f"blocked_precision_{src}_depth"), f.get(f"blocked_recall_{src}_depth")
            typer.echo(
                f"  blocked head: precision {'-' if p is None else f'{p:.2f}'}, recall "
                f"{'-' if r is None else f'{r:.2f}'} ({100 * (f.get('blocked_rate') or 0):.1f}% "
                "of the held-out samples are blocked)"
            )
    if f.get("depth_abs_rel") is not None:
        typer.echo(
            f"depth: abs rel {f['depth_abs_rel']:.3f}, RMSE {f['depth_rmse_m']:.3f} m, "
            f"delta<1.25 {f['depth_delta1']:.3f}"
        )
    typer.echo(f"wrote {out / 'metrics.json'}, {out / 'model.pt'}, {out / 'qa' / 'index.html'}")


def register(app: typer.Typer) -> None:
    app.command()(train)
