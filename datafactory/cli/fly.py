"""`datafactory fly`: the paper's test flights (the exploration experiment)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from datafactory.cli.common import (
    ForceOpt,
    LogLevelOpt,
    ManifestArg,
    OutOpt,
    SchedulerOpt,
    WorkersOpt,
    domain_errors,
    load,
    out_dir,
)
from datafactory.config.registry import POLICIES

PolicyOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--policy",
        help=f"A policy to fly (repeat for several): {', '.join(POLICIES.names)}, "
        "model:PATH or model-gt-depth:PATH. Default: \\[flights] policies.",
        show_default=False,
    ),
]
FlightsOpt = Annotated[
    int | None,
    typer.Option(
        "--flights", min=1, help="Flights per policy and mode (default: \\[flights] count)."
    ),
]


@domain_errors
def fly(
    manifest: ManifestArg,
    out: OutOpt = None,
    policy: PolicyOpt = None,
    flights: FlightsOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    log_level: LogLevelOpt = None,
) -> None:
    """Test flights: every policy from the same random starts toward the same random
    targets, in the \\[flights] modes (3D, 2D); writes OUT/flights.json, one .npz per
    flight and the QA page OUT/report/index.html. Resumes after a kill."""
    from rich import progress as rp

    from datafactory.errors import OutDirError
    from datafactory.flights.driver import run_flights
    from datafactory.flights.metrics import versus
    from datafactory.io.location import is_remote

    man = load(manifest)
    rd = out_dir(man, out)
    if is_remote(rd.root):
        raise OutDirError(f"--out {rd}: flights are written to a local folder, not a URL")
    o = Path(rd.root)
    with rp.Progress(
        rp.TextColumn("{task.description}"),
        rp.BarColumn(),
        rp.MofNCompleteColumn(),
        rp.TimeElapsedColumn(),
        rp.TimeRemainingColumn(),
        transient=False,
    ) as bar:

        def progress(total: int, already: int):
            task = bar.add_task("flights", total=total, completed=already)
            return lambda n: bar.advance(task, n)

        res = run_flights(
            man,
            o,
            policies=policy or None,
            n_flights=flights,
            workers=workers,
            scheduler=scheduler,
            force=force,
            progress=progress,
        )
    for mode, rec in res["modes"].items():
        for name, s in rec["policies"].items():
            nv, sp = s["new_voxels_per_pose"], s["surface_seen_pct"]
            typer.echo(
                f"{mode} {name}: {s['flights']} flights, new voxels/pose "
                f"{_f(nv['mean'], '.1f')}, surface seen {_f(sp['mean'], '.2f')}%, steps "
                f"{_f(s['steps']['mean'], '.1f')}, collisions {s['collisions']}, step "
                f"{_f(s['step_s']['median'], '.4f')} s; ends: "
                + ", ".join(f"{k} {v}" for k, v in s["ends"].items())
            )
        for line in versus(rec["policies"]):
            typer.echo(f"{mode}: {line}")
    typer.echo(
        f"{res['made']} flights flown, {res['kept']} kept -> {o / 'flights.json'}; "
        f"QA page: {res['report']}"
    )


def _f(x: float | None, fmt: str) -> str:
    return "n/a" if x is None else format(x, fmt)


@domain_errors
def poses(
    flights_out: Annotated[
        Path, typer.Argument(help="A `datafactory fly` output folder.", show_default=False)
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The poses file to write (.npz).")],
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy",
            help="Only this policy's flights (repeat for several; as given to fly).",
            show_default=False,
        ),
    ] = None,
    mode: Annotated[
        list[str] | None,
        typer.Option("--mode", help="Only this mode's flights (3d, 2d).", show_default=False),
    ] = None,
) -> None:
    """The poses flown in FLIGHTS_OUT, as a poses file for a manifest's \\[poses] file: a
    run of the flights' scenes labels the states the pilot flew into (DAgger)."""
    from datafactory.errors import ManifestError
    from datafactory.flights.flown import flown_poses
    from datafactory.io.atomic import write_npz

    if out.suffix != ".npz":
        raise ManifestError(f"--out {out}: a poses file is an .npz")
    pf = flown_poses(flights_out, policy or (), mode or ())
    write_npz(out, pf.arrays())
    for name, rec in pf.source["read"].items():
        ends = ", ".join(f"{k} {v}" for k, v in sorted(rec["ends"].items()))
        typer.echo(f"{name}: {rec['flights']} flights, {rec['poses']} poses; ends: {ends}")
    counts = pf.counts(int(pf.scene_id.max()) + 1)
    typer.echo(
        f"{len(pf.pose)} poses in {int((counts > 0).sum())} scenes "
        f"({int(counts[counts > 0].min())}-{int(counts.max())} a scene) -> {out}"
    )


def register(app: typer.Typer) -> None:
    app.command()(fly)
    app.command()(poses)
