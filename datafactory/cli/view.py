"""`datafactory view`: one sample of a finished run in 3D (a rerun recording)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from datafactory.cli.common import DirArg, domain_errors


@domain_errors
def view(
    run_dir: DirArg,
    i: Annotated[int, typer.Option("--sample", "-s", help="Sample index in dataset order.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Write the recording here (.rrd; open it with `rerun FILE`). Default: open "
            "the rerun viewer where there is a display, else sample-I.rrd.",
        ),
    ] = None,
) -> None:
    """Show one sample in 3D with rerun: the scene mesh, the camera frustum with its image
    and depth, the depth point cloud, the painted mesh, the K candidate cameras and the
    Goto and Lookat rays. Needs the view extra: pip install 'datafactory\\[view]'."""
    from datafactory.viewer import write_recording

    spawn = out is None and bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if out is None and not spawn:
        out = Path(f"sample-{i}.rrd")
    v = write_recording(run_dir, i, out, spawn=spawn)
    where = "the rerun viewer" if spawn else f"{out} (open it with `rerun {out}`)"
    typer.echo(
        f"sample {i} (scene {v.scene_id}): {len(v.scene.faces)} scene triangles, "
        f"{len(v.points)} depth points, {len(v.paint.faces)} painted triangles, "
        f"{len(v.candidate_T)} candidate cameras -> {where}"
    )


def register(app: typer.Typer) -> None:
    app.command()(view)
