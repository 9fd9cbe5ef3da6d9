"""Where each key of a TOML text is: line and column, which :mod:`tomllib` does not give.

A small scanner, not a parser: it runs on text that :func:`tomllib.loads` has already
accepted, follows table headers (``[a.b]``, ``[[a]]``), dotted and quoted keys, inline
tables and arrays (also across lines), and skips strings (multi-line ones too) and
comments. Whatever it does not understand ends the scan; the keys found so far keep their
places, so an error message loses its line number at worst, never its text.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass

Path = tuple[str | int, ...]
"""A key's path: table and key names, and an array element's index."""

_BARE = re.compile(r"[A-Za-z0-9_-]+")
_SCALAR_END = set(",]}#\n")


@dataclass(frozen=True)
class Place:
    """Where a key is written: 1-based line, and 1-based columns of the key and its value
    (for a table header, both are the header's first name)."""

    line: int
    key_col: int
    value_col: int


class _Stop(Exception):
    """Text the scanner does not follow (it is valid TOML: tomllib read it)."""


class _Scanner:
    def __init__(self, text: str) -> None:
        self.s = text
        self.i = 0
        self.starts = [0] + [m.end() for m in re.finditer("\n", text)]
        self.places: dict[Path, Place] = {}
        self.tables: dict[Path, int] = {}  # [[array]] tables: elements so far

    # -- positions
    def _lc(self, at: int) -> tuple[int, int]:
        line = bisect.bisect_right(self.starts, at)
        return line, at - self.starts[line - 1] + 1

    def _put(self, path: Path, key_at: int, value_at: int) -> None:
        line, kcol = self._lc(key_at)
        vline, vcol = self._lc(value_at)
        self.places.setdefault(path, Place(line, kcol, vcol if vline == line else kcol))

    # -- characters
    def _peek(self, n: int = 1) -> str:
        return self.s[self.i : self.i + n]

    def _blank(self, newlines: bool) -> None:
        """Skip spaces (and newlines and comments when ``newlines``)."""
        while self.i < len(self.s):
            c = self.s[self.i]
            if c in " \t\r" or (newlines and c == "\n"):
                self.i += 1
            elif newlines and c == "#":
                end = self.s.find("\n", self.i)
                self.i = len(self.s) if end < 0 else end
            else:
                return

    def _expect(self, c: str) -> None:
        if self._peek() != c:
            raise _Stop
        self.i += 1

    # -- pieces
    def _string(self) -> str:
        s, i = self.s, self.i
        for quote in ('"""', "'''"):
            if s.startswith(quote, i):
                j = i + 3
                while True:
                    end = s.find(quote, j)
                    if end < 0:
                        raise _Stop
                    if quote == '"""' and _escaped(s, end):
                        j = end + 1
                        continue
                    break
                while s.startswith(quote[0], end + 3):  # up to two quotes end the content
                    end += 1
                self.i = end + 3
                return s[i + 3 : end]
        quote = s[i]
        j = i + 1
        while j < len(s) and s[j] != "\n":
            if s[j] == "\\" and quote == '"':
                j += 2
                continue
            if s[j] == quote:
                self.i = j + 1
                raw = s[i + 1 : j]
                return raw if quote == "'" else _unescape(raw)
            j += 1
        raise _Stop

    def _key(self) -> tuple[Path, int]:
        """A dotted key and the offset where it starts."""
        self._blank(newlines=False)
        start = self.i
        parts: list[str | int] = []
        while True:
            self._blank(newlines=False)
            c = self._peek()
            if c in ('"', "'"):
                parts.append(self._string())
            else:
                m = _BARE.match(self.s, self.i)
                if not m:
                    raise _Stop
                parts.append(m.group())
                self.i = m.end()
            self._blank(newlines=False)
            if self._peek() != ".":
                return tuple(parts), start
            self.i += 1

    def _value(self, path: Path) -> None:
        c = self._peek()
        if c in ('"', "'"):
            self._string()
        elif c == "{":
            self.i += 1
            while True:
                self._blank(newlines=True)  # TOML 1.1 allows newlines; tolerate them
                if self._peek() == "}":
                    self.i += 1
                    return
                self._pair(path)
                self._blank(newlines=True)
                if self._peek() == ",":
                    self.i += 1
        elif c == "[":
            self.i += 1
            n = 0
            while True:
                self._blank(newlines=True)
                if self._peek() == "]":
                    self.i += 1
                    return
                self._put((*path, n), self.i, self.i)
                self._value((*path, n))
                self._blank(newlines=True)
                if self._peek() == ",":
                    self.i += 1
                    n += 1
        else:
            j = self.i
            while j < len(self.s) and self.s[j] not in _SCALAR_END:
                j += 1
            if j == self.i:
                raise _Stop
            self.i = j

    def _pair(self, table: Path) -> None:
        key, at = self._key()
        self._expect("=")
        self._blank(newlines=False)
        path = (*table, *key)
        for n in range(len(table) + 1, len(path)):  # a.b = 1 also defines table a
            self._put(path[:n], at, at)
        self._put(path, at, self.i)
        self._value(path)

    def scan(self) -> dict[Path, Place]:
        table: Path = ()
        try:
            while True:
                self._blank(newlines=True)
                if self.i >= len(self.s):
                    break
                if self._peek(2) == "[[":
                    self.i += 2
                    name, at = self._key()
                    self._expect("]")
                    self._expect("]")
                    n = self.tables.get(name, 0)
                    self.tables[name] = n + 1
                    self._put(name, at, at)
                    table = (*name, n)
                    self._put(table, at, at)
                elif self._peek() == "[":
                    self.i += 1
                    table, at = self._key()
                    self._expect("]")
                    for n in range(1, len(table)):
                        self._put(table[:n], at, at)
                    self._put(table, at, at)
                else:
                    self._pair(table)
        except (_Stop, IndexError):
            pass
        return self.places


def _escaped(s: str, at: int) -> bool:
    """Whether the character at ``at`` follows an odd run of backslashes."""
    n = 0
    while at - n - 1 >= 0 and s[at - n - 1] == "\\":
        n += 1
    return n % 2 == 1


def _unescape(raw: str) -> str:
    # Keys rarely hold escapes; the common ones are enough to match tomllib's key.
    return raw.replace('\\"', '"').replace("\\\\", "\\").replace("\\t", "\t")


def key_places(text: str) -> dict[Path, Place]:
    """Each key, table header and array element of a TOML ``text`` by its path.

    Parameters
    ----------
    text : str
        A TOML document that :func:`tomllib.loads` accepts.

    Returns
    -------
    dict
        ``("labels", "kx")`` for ``kx`` under ``[labels]`` (or ``labels.kx = ...``, or
        ``labels = {kx = ...}``), ``("scenes", "files", 0)`` for the first element of
        that array, ``("labels",)`` for the table header; the first place a path is
        written wins.
    """
    return _Scanner(text).scan()


def place_of(places: dict[Path, Place], path: Path) -> tuple[Place, bool] | None:
    """The place of ``path``, or of its longest prefix that has one (a validator's error
    on a whole table names the table's header): ``(place, exact)``."""
    for n in range(len(path), 0, -1):
        p = places.get(tuple(path[:n]))
        if p is not None:
            return p, n == len(path)
    return None
