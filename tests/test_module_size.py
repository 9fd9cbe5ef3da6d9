"""No module of the package is longer than :data:`MAX_MODULE_LINES` lines, but the known
exceptions listed here (each with why), so a new long module fails at once."""

from __future__ import annotations

from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "datafactory"
MAX_MODULE_LINES = 700
KNOWN_LONG: set[str] = set()
"""Modules (relative to ``datafactory/``) allowed over the limit for now; remove one when
it is split."""


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_no_new_module_is_longer_than_700_lines():
    long = {
        str(p.relative_to(PKG)): _lines(p)
        for p in sorted(PKG.rglob("*.py"))
        if _lines(p) > MAX_MODULE_LINES
    }
    new = {k: n for k, n in long.items() if k not in KNOWN_LONG}
    assert not new, f"split these into modules of at most {MAX_MODULE_LINES} lines: {new}"


def test_every_known_exception_is_still_long():
    """A module split below the limit leaves the list, so the list stays the truth."""
    short = sorted(k for k in KNOWN_LONG if _lines(PKG / k) <= MAX_MODULE_LINES)
    assert not short, f"now at most {MAX_MODULE_LINES} lines: remove {short} from KNOWN_LONG"
