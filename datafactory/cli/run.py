"""The commands that make a dataset: validate, scenes, capture, run, label."""

from __future__ import annotations

from typing import Annotated

import typer

from datafactory.cli.common import (
    ForceOpt,
    LogLevelOpt,
    ManifestArg,
    OutOpt,
    RunDirArg,
    SchedulerOpt,
    WorkersOpt,
    domain_errors,
    fail_each,
    load,
    out_dir,
)


@domain_errors
def validate(manifest: ManifestArg) -> None:
    """Check a manifest and load every scene file it names; print its hash and size.
    Writes nothing."""
    from datafactory.errors import ManifestError
    from datafactory.pipeline import check_pose_file, check_scene_files
    from datafactory.run import estimate_memory

    try:
        man = load(manifest)
    except ManifestError as exc:
        fail_each(exc)
    files = check_scene_files(man)
    poses = check_pose_file(man)
    checked = f", {len(files)} scene files load and fit a camera" if files else ""
    typer.echo(
        f"{manifest}: ok (hash {man.hash()[:12]}, {man.run.shards} shards x "
        f"{man.run.samples_per_shard} samples{checked}; about "
        f"{estimate_memory(man) / 2**30:.2f} GiB of memory per worker)"
    )
    if poses:
        typer.echo(poses)


@domain_errors
def scenes(
    manifest: ManifestArg,
    out: OutOpt = None,
    check: Annotated[
        bool,
        typer.Option(
            "--check",
            help="Print each scene's triangles, bounds, up axis and units, textured share, "
            "remapped colours and pose acceptance rate; write nothing. Exit 1 if a scene "
            "has no free camera position.",
        ),
    ] = False,
) -> None:
    """Stage 1a: build (or import) every scene of the run into OUT/scenes/."""
    from datafactory.io.lock import RunLock
    from datafactory.io.outdir import check_out
    from datafactory.progress import RunProgress
    from datafactory.run import plan_run

    man = load(manifest)
    if check:
        _check_scenes(man)
        return
    o = out_dir(man, out)
    check_out(o.root)
    with RunLock(o.root), RunProgress(man) as prog:
        plan = plan_run(man, o, scene_progress=prog.scene_done)
    typer.echo(f"{len(plan.scene_files)} scenes in {o.scenes_dir}")


def _check_scenes(man) -> None:  # a Manifest
    from datafactory.pipeline import check_scene

    n = man.scenes.n_scenes
    bad = 0
    for sid in range(n):
        c = check_scene(man, sid)
        lo, hi = c["bounds_m"]
        size = "x".join(f"{b - a:.2f}" for a, b in zip(lo, hi, strict=True))
        remapped = c["remapped_texels"] + c["remapped_vertex_colors"]
        typer.echo(
            f"scene {sid}: {c['source']}\n"
            f"  triangles {c['triangles']:,}; bounds {lo} .. {hi} m ({size} m)\n"
            f"  up axis {c['up_axis']} ({c['up_axis_why']}); units: {c['units']}\n"
            f"  textured faces {100 * c['textured_faces']:.1f}% ({len(c['textures'])} "
            f"textures); remapped from paint red: {c['remapped_texels']:,} texels, "
            f"{c['remapped_vertex_colors']:,} vertex colours, {c['remapped_materials']} "
            f"materials{' (' + str(remapped) + ' in all)' if remapped else ''}\n"
            f"  pose acceptance {100 * c['pose_acceptance']:.1f}% of uniform positions"
        )
        for w in c["warnings"]:
            typer.echo(f"  warning: {w}")
        if c["pose_acceptance"] == 0:
            typer.echo("  no free camera position: is the scene closed, are its units right?")
            bad += 1
    typer.echo(f"{n} scenes checked, {bad} without free camera positions")
    if bad:
        raise typer.Exit(1)


@domain_errors
def capture(
    manifest: ManifestArg,
    out: OutOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    log_level: LogLevelOpt = None,
) -> None:
    """Stages 1-2: scenes, collision-free poses and RGB-D captures, without labels; then
    the index, the dataset card and the QA page. Resumes after a kill."""
    from datafactory.config import derive
    from datafactory.run import run_dataset

    man = load(manifest)
    man = derive(man, labels={"enabled": False})
    res = run_dataset(man, out_dir(man, out), workers=workers, force=force, scheduler=scheduler)
    typer.echo(
        f"{res['samples']} samples ({res['made']} shards made, {res['skipped']} kept) -> {res['index']}"
    )


@domain_errors
def run(
    manifest: ManifestArg,
    out: OutOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    log_level: LogLevelOpt = None,
) -> None:
    """The whole job: scenes, collision-free poses, RGB-D captures and Goto/Lookat labels,
    shard by shard; then the index and the dataset card (OUT/README.md), the audits
    (\\[audit]: the dense k = 9 grid against the sparse k = 3 one, paint against exact
    visibility) and the QA page OUT/report/index.html. Resumes after a kill; --force
    starts over."""
    from datafactory.run import run_dataset

    man = load(manifest)
    res = run_dataset(man, out_dir(man, out), workers=workers, force=force, scheduler=scheduler)
    typer.echo(
        f"{res['samples']} samples ({res['made']} shards made, {res['skipped']} kept) -> {res['index']}"
    )
    if res["report"]:
        typer.echo(f"QA report: {res['report']}")


@domain_errors
def label(
    run_dir: RunDirArg,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    log_level: LogLevelOpt = None,
) -> None:
    """Stages 3-7: (re)compute the Goto/Lookat labels of every complete shard in DIR."""
    from dataclasses import replace

    from rich import progress as rp

    from datafactory.executor import open_executor
    from datafactory.io.lock import RunLock
    from datafactory.pipeline import make_plan, relabel_shard, shard_is_complete

    man = run_dir.state_manifest("label a directory written by `datafactory run` or `capture`")
    index = run_dir.read_index("the run has not finished; run it again first")
    plan = make_plan(man, run_dir, run_dir.scene_files(index))
    with RunLock(run_dir.root):
        done = [i for i in range(man.run.shards) if shard_is_complete(plan, i)]
        total = sum(man.run.samples_in_shard(i) for i in done)
        with (
            rp.Progress(
                rp.TextColumn("{task.description}"),
                rp.BarColumn(),
                rp.MofNCompleteColumn(),
                rp.TimeRemainingColumn(),
                transient=False,
            ) as bar,
            open_executor(workers, scheduler, len(done), man.render.threads) as executor,
        ):
            task = bar.add_task(f"labels ({len(done)} shards)", total=total)
            executor.map_shards(
                replace(plan, render_threads=executor.render_threads),
                done,
                relabel_shard,
                progress=lambda n: bar.advance(task, n),
            )
    typer.echo(f"labelled {total} samples in {len(done)} shards of {run_dir}")


def register(app: typer.Typer) -> None:
    for fn in (validate, scenes, capture, run, label):
        app.command()(fn)
