"""The `datafactory` command line. User mistakes become one line and exit code 2.

One module per group of commands, each with a ``register(app)``; they import only
:mod:`datafactory.cli.common`, never this package, so there is no import cycle.
"""

from __future__ import annotations

import typer

from datafactory.cli import audit, bench, export, fly, inspect, run, train

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="A reproducible dataset factory for learned drone exploration (GoToNet labels).",
)

# In the order `datafactory --help` lists them.
for _module in (run, audit, export, bench, inspect, train, fly):
    _module.register(app)


def main() -> None:  # pragma: no cover - console entry
    app()
