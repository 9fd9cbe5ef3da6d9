"""The CLI's own options: --version, --log-level, and help texts that keep their
bracketed text (Rich markup ate `[scenes]` in `bench --help`, `[audit]` in `run`'s and
`datafactory[view]` in `view`'s): every command is checked."""

from __future__ import annotations

import re

import pytest
import typer
from typer.core import TyperGroup
from typer.testing import CliRunner

from datafactory.cli import app

runner = CliRunner()


def cli(*args: str):
    return runner.invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1", "COLUMNS": "200"})


def test_version_prints_the_code_version():
    res = cli("--version")
    assert res.exit_code == 0 and re.fullmatch(r"datafactory 0\.1\.0\S*\n", res.stdout)


def test_a_bad_log_level_is_one_line_naming_the_accepted_ones():
    res = cli("--log-level", "loud", "validate", "manifests/smoke.toml")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "error: --log-level 'loud': accepted: debug, info, warning, error"
    ]


def test_bench_help_keeps_the_scenes_section_name():
    res = cli("bench", "--help")
    assert res.exit_code == 0 and "whose [scenes] replace the defaults" in res.stdout


def _commands(cmd, path: tuple[str, ...] = ()):
    """Every command under ``cmd`` (a click command) with the words that invoke it."""
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


COMMANDS = list(_commands(typer.main.get_command(app)))
BRACKETED = re.compile(r"\\?\[([^\[\]]+)\]")


def _written(cmd) -> set[str]:
    """The bracketed text of a command's docstring and its parameters' help, as written
    (a Rich escape ``\\[`` read as the ``[`` it stands for)."""
    texts = [cmd.help or "", *(getattr(p, "help", None) or "" for p in cmd.params)]
    return {f"[{m}]" for t in texts for m in BRACKETED.findall(t)}


def test_every_command_has_bracketed_help_to_check():
    # The walk below must reach the commands whose brackets went missing.
    names = {" ".join(path) for path, cmd in COMMANDS if _written(cmd)}
    assert {"run", "candidates", "view", "fly", "bench", "train"} <= names


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_every_command_help_keeps_its_bracketed_text(path, cmd):
    res = cli(*path, "--help")
    assert res.exit_code == 0, res.output
    # The panels' borders and line breaks out, so a wrapped phrase reads as one line.
    shown = " ".join(re.sub(r"[│╭╮╰╯─]", " ", res.stdout).split())
    missing = sorted(t for t in _written(cmd) if " ".join(t.split()) not in shown)
    assert not missing, f"`datafactory {' '.join(path)} --help` lost {missing}"
    assert "\\[" not in shown, "a Rich escape shows as a backslash"


def test_every_command_that_starts_a_cluster_takes_log_level():
    starts = {" ".join(p) for p, c in COMMANDS if any(q.name == "workers" for q in c.params)}
    with_option = {" ".join(p) for p, c in COMMANDS if any(q.name == "log_level" for q in c.params)}
    assert {"run", "capture", "label", "fly", "audit density", "audit visibility"} <= starts
    assert starts | {"bench"} == with_option


def test_a_commands_bad_log_level_is_the_same_one_line():
    res = cli("fly", "manifests/flights-smoke.toml", "--log-level", "loud")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "error: --log-level 'loud': accepted: debug, info, warning, error"
    ]
