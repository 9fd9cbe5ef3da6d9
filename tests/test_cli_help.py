"""The CLI's own options: --version, --log-level, and help texts that keep their
[section] names (Rich markup ate `[scenes]` in `bench --help`)."""

from __future__ import annotations

import re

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
