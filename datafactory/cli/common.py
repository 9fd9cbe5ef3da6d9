"""What every command module shares: domain errors as one line, loading a manifest, and
the options and arguments that several commands take (declared once, here)."""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from datafactory.errors import DatafactoryError, ManifestError
from datafactory.io.location import Location, as_location
from datafactory.io.rundir import RunDir

ManifestArg = Annotated[Path, typer.Argument(help="Run manifest (TOML).")]
# Output folders are locations (datafactory.io.location): a local path or a URL such as
# s3://bucket/run, parsed here so that a URL keeps its "//".
DirArg = Annotated[
    Path,
    typer.Argument(
        help="A finished run's output directory or URL (has its index).", parser=as_location
    ),
]
RunDirArg = Annotated[
    RunDir,
    typer.Argument(help="A run's output directory or URL (has its run state).", parser=RunDir.at),
]
OutOpt = Annotated[
    Path | None,
    typer.Option(
        "--out",
        "-o",
        help="Output directory, or a URL such as s3://bucket/run (default: out/<run name>).",
        parser=as_location,
    ),
]
WorkersOpt = Annotated[
    int | None,
    typer.Option(
        "--workers",
        help="Worker processes of a local Dask cluster (default: one per core); 0 = in-process.",
        show_default=False,
        min=0,
        max=1024,
    ),
]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        envvar="DASK_SCHEDULER_ADDRESS",
        help="Use an existing Dask scheduler, e.g. tcp://HOST:8786.",
    ),
]
LOG_LEVELS = ("debug", "info", "warning", "error")


def set_log_level(level: str | None) -> None:
    """Show messages of the standard logging module (Dask's too) from ``level`` up on
    stderr; None leaves the level as it is. A level not in :data:`LOG_LEVELS` is one line
    and exit code 2."""
    if level is None:
        return
    if level.lower() not in LOG_LEVELS:
        _fail(f"--log-level {level!r}: accepted: {', '.join(LOG_LEVELS)}")
    logging.basicConfig(format="%(levelname)s %(name)s: %(message)s")  # once: the handler
    logging.getLogger().setLevel(level.upper())


LOG_LEVEL_HELP = (
    f"Messages of the standard logging module shown on stderr: {', '.join(LOG_LEVELS)}; "
    "info adds the Dask cluster's (scheduler, nannies, workers)."
)
LogLevelOpt = Annotated[
    str | None,
    typer.Option(
        "--log-level",
        help=LOG_LEVEL_HELP + " Default: warning, or datafactory --log-level.",
        callback=set_log_level,
        show_default=False,
        case_sensitive=False,
    ),
]
"""For the commands that start a cluster; the option parses and applies the level."""

ForceOpt = Annotated[
    bool,
    typer.Option(
        "--force/--no-force",
        help="Regenerate everything, even if OUT was made from another manifest.",
    ),
]


def _fail(msg: str, code: int = 2) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def fail_each(exc: ManifestError) -> NoReturn:
    """Each problem of a manifest on a line of its own (``validate``), and exit code 2;
    the other commands print them on one line."""
    for line in exc.problems:
        typer.echo(f"error: {line}", err=True)
    raise typer.Exit(2)


def domain_errors(fn):
    """A command that turns a :class:`DatafactoryError` into one line and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except DatafactoryError as exc:
            _fail(str(exc))
        except OSError as exc:  # the disk's say: read-only, full, no permission
            where = f"{exc.filename}: " if exc.filename else ""
            _fail(f"{where}{exc.strerror or exc}")
        except KeyboardInterrupt:
            typer.echo(
                "interrupted: finished shards are kept; run the same command again to resume",
                err=True,
            )
            raise typer.Exit(130) from None

    return wrapper


def load(manifest: Path):
    from datafactory.manifest import load_manifest

    return load_manifest(manifest)


def out_dir(man, out: Location | None) -> RunDir:
    """``--out``, or ``out/<run name>``: the run directory, made here once."""
    return RunDir(out if out is not None else Path("out") / man.run.name)
