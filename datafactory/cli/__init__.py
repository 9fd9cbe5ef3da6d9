"""The `datafactory` command line. User mistakes become one line and exit code 2.

One module per group of commands, each with a ``register(app)``; they import only
:mod:`datafactory.cli.common`, never this package, so there is no import cycle.
"""

from __future__ import annotations

from typing import Annotated

import typer

from datafactory.cli import audit, bench, experiment, export, fly, inspect, run, train, view
from datafactory.cli.common import LOG_LEVEL_HELP, set_log_level

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="A reproducible dataset factory for learned drone exploration (GoToNet labels).",
)


def _version(value: bool) -> None:
    if value:
        from datafactory.version import code_version

        typer.echo(f"datafactory {code_version()}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print the version and exit.", is_eager=True, callback=_version
        ),
    ] = False,
    log_level: Annotated[
        str,
        typer.Option("--log-level", help=LOG_LEVEL_HELP, case_sensitive=False),
    ] = "warning",
) -> None:
    set_log_level(log_level)


# In the order `datafactory --help` lists them.
for _module in (run, audit, export, bench, inspect, view, train, fly, experiment):
    _module.register(app)


def main() -> None:  # pragma: no cover - console entry
    app()
