"""One command per stage, to look at what a stage does to one sample of a finished run.

``datafactory run`` chains the stages shard by shard; these commands re-run a single
stage on one sample and write what it made to a file a person can open (PLY meshes
and point clouds, PNG images) or print it as a table. They never modify the run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from datafactory.cli.common import DirArg, ManifestArg, domain_errors, load

SampleOpt = Annotated[int, typer.Option("--sample", "-s", help="Sample index in dataset order.")]


def _context(run_dir: Path):
    from datafactory.pipeline import FinishedRun

    return FinishedRun(run_dir)


def _sample(ctx, i: int):
    from datafactory.errors import ShardError

    if not 0 <= i < len(ctx.ds):
        raise ShardError(f"--sample {i}: the run has samples 0..{len(ctx.ds) - 1}")
    return ctx.capture(i)


@domain_errors
def sample(
    manifest: ManifestArg,
    shard: Annotated[int, typer.Option(help="Shard id whose poses to draw.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Write the poses as JSON here (else print).")
    ] = None,
) -> None:
    """Stage 1b: draw one shard's collision-free poses (no images); prints rejections.
    With \\[poses] file, the poses the shard takes from it (nothing drawn or rejected)."""
    from datafactory.pipeline import build_scene, file_poses, scene_for_shard
    from datafactory.render import make_renderer
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.poses import PoseDraws, sample_poses

    man = load(manifest)
    scene_id = scene_for_shard(man, shard, man.scenes.n_scenes)
    scene = build_scene(man, scene_id)
    r = make_renderer(man.render.backend, scene)
    n = man.run.samples_in_shard(shard)
    if man.poses.file is not None:
        draws = PoseDraws(file_poses(man, shard, scene_id, n), 0, 0)
    else:
        draws = sample_poses(
            r, scene.bounds, man.poses, n, rng_for(man.run.seed, Stage.POSES, shard)
        )
    rec = {
        "shard": shard,
        "scene_id": scene_id,
        "rejected": draws.rejected,
        "T_world_cam": draws.poses.tolist(),
        "clearance_m": [float(x) for x in r.distance(draws.poses[:, :3, 3])],
    }
    text = json.dumps(rec, indent=1)
    if out is None:
        typer.echo(text)
    else:
        out.write_text(text + "\n")
        typer.echo(
            f"{len(draws.poses)} poses of shard {shard} (scene {scene_id}) -> {out}; "
            f"rejected {draws.rejected}"
        )


@domain_errors
def backproject(
    run_dir: DirArg,
    i: SampleOpt = 0,
    out: Annotated[Path, typer.Option(help="Coloured point cloud (.ply).")] = Path("points.ply"),
) -> None:
    """Stage 3: one sample's pixels as world points (a coloured PLY point cloud)."""
    import trimesh

    from datafactory.stages.backproject import backproject_depth

    ctx = _context(run_dir)
    _, depth, pose = _sample(ctx, i)
    bp = backproject_depth(depth, ctx.intr, pose)
    rgb = np.asarray(ctx.ds[i]["rgb"]).reshape(-1, 3)[bp.valid.ravel()]
    cloud = trimesh.PointCloud(
        bp.points[bp.valid], colors=np.c_[rgb, np.full(len(rgb), 255, np.uint8)]
    )
    cloud.export(out)
    typer.echo(f"{int(bp.valid.sum())} points of sample {i} -> {out}")


@domain_errors
def paint(
    run_dir: DirArg,
    i: SampleOpt = 0,
    out: Annotated[
        Path, typer.Option(help="Painted mesh (.ply), red, with the scene beside it.")
    ] = Path("paint.ply"),
) -> None:
    """Stage 4: one sample's gradient-culled painted mesh (kept triangles + splats) as PLY."""
    import trimesh

    from datafactory.stages.paint import paint as paint_mesh

    ctx = _context(run_dir)
    _, depth, pose = _sample(ctx, i)
    pm = paint_mesh(depth, ctx.intr, pose, ctx.man.labels)
    used = np.unique(pm.faces)
    remap = np.full(len(pm.vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    mesh = trimesh.Trimesh(
        pm.vertices[used],
        remap[pm.faces],
        process=False,
        face_colors=np.tile([255, 0, 0, 255], (len(pm.faces), 1)),
    )
    mesh.export(out)
    typer.echo(
        f"sample {i}: {pm.kept_triangles} triangles kept, {pm.culled_triangles} culled "
        f"(gradient >= {pm.threshold:.3g}), {pm.splat_points} splats -> {out}"
    )


@domain_errors
def candidates(run_dir: DirArg, i: SampleOpt = 0) -> None:
    """Stage 5: one sample's K candidates (K = kx x ky, the grid's sides in \\[labels]; one
    row of kx in 2D): their pixels, moves and validity, as a table."""
    from rich.console import Console
    from rich.table import Table

    from datafactory.stages.candidates import (
        candidate_pixel_index,
        candidate_pixels,
        candidate_poses,
        candidate_valid,
    )

    ctx = _context(run_dir)
    _, depth, pose = _sample(ctx, i)
    lab = ctx.man.labels
    pix = candidate_pixels(ctx.intr, *lab.grid)
    valid = candidate_valid(depth, pix, lab.step_m, ctx.man.poses.clearance_m)
    poses = candidate_poses(pose, ctx.intr, pix, lab.step_m)
    rows, cols = candidate_pixel_index(pix, ctx.intr.shape)
    t = Table(title=f"sample {i}: K = {len(pix)} candidates, step {lab.step_m} m")
    for col in ("k", "pixel (x, y)", "depth there, m", "valid", "new position (world), m"):
        t.add_column(col)
    for k in range(len(pix)):
        t.add_row(
            str(k),
            f"({pix[k, 0]:.1f}, {pix[k, 1]:.1f})",
            f"{depth[rows[k], cols[k]]:.2f}",
            "yes" if valid[k] else "no (would collide)",
            np.array2string(poses[k][:3, 3], precision=2),
        )
    Console().print(t)


@domain_errors
def count(
    run_dir: DirArg,
    i: SampleOpt = 0,
    out: Annotated[
        Path | None, typer.Option(help="Write each candidate's painted view as PNG here.")
    ] = None,
) -> None:
    """Stage 6: render one sample's K candidates with paint, count unseen pixels N, weigh.

    Prints N and the centroid m per candidate, the Goto and Lookat this gives, and
    whether they equal the labels stored in the shard.
    """
    import cv2

    from datafactory.camera import Pose
    from datafactory.labels.weighting import goto_lookat
    from datafactory.render.base import PAINT_RGB
    from datafactory.stages.candidates import candidate_pixels, candidate_poses, candidate_valid
    from datafactory.stages.count import count_unseen
    from datafactory.stages.paint import paint as paint_mesh

    ctx = _context(run_dir)
    scene_id, depth, pose = _sample(ctx, i)
    man, intr = ctx.man, ctx.intr
    lab = man.labels
    r = ctx.renderer(scene_id)
    pix = candidate_pixels(intr, *lab.grid)
    valid = candidate_valid(depth, pix, lab.step_m, man.poses.clearance_m)
    poses = candidate_poses(pose, intr, pix, lab.step_m)
    pm = paint_mesh(depth, intr, pose, lab)
    overlay = r.make_overlay(pm.vertices, pm.faces)
    counts = np.zeros(len(pix), np.int64)
    cents = np.full((len(pix), 2), np.nan, np.float32)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    for k in np.flatnonzero(valid):
        f = r.render(intr, Pose(poses[k]), overlay)
        u = count_unseen(f.rgb, f.depth_m > 0, PAINT_RGB, lab.delta_e_threshold)
        counts[k], cents[k] = u.count, u.centroid
        if out is not None:
            cv2.imwrite(str(out / f"sample-{i:05d}-candidate-{k:02d}.png"), f.rgb[..., ::-1])
    goto, lookat, non_exp = goto_lookat(
        counts,
        cents,
        pix,
        depth,
        intr.shape,
        lab.non_exposing_fraction,
        lab.fallback_row(intr.height),
    )
    hw = intr.width * intr.height
    for j in range(len(pix)):
        state = (
            f"N = {counts[j]:6d} ({counts[j] / hw:6.2%})  m = ({cents[j, 0]:.1f}, {cents[j, 1]:.1f})"
            if valid[j]
            else "invalid (would collide)"
        )
        typer.echo(f"candidate {j} at ({pix[j, 0]:.1f}, {pix[j, 1]:.1f}): {state}")
    stored = ctx.ds[i]
    same = (
        "goto" in stored
        and np.array_equal(stored["goto"], goto)
        and np.array_equal(stored["lookat"], lookat)
    )
    typer.echo(
        f"goto ({goto[0]:.1f}, {goto[1]:.1f})  lookat ({lookat[0]:.1f}, {lookat[1]:.1f})"
        f"{'  non-exposing: deepest pixel' if non_exp else ''}; "
        f"{'equal to' if same else 'DIFFERENT from'} the stored labels"
    )


def register(app: typer.Typer) -> None:
    for fn in (sample, backproject, paint, candidates, count):
        app.command()(fn)
