"""What datafactory may write into, and delete from, an output directory.

An OUT is *ours* when it holds a ``run.json`` that datafactory wrote (a manifest hash
and the resolved manifest). ``--force`` only ever removes, from an OUT that is ours,
the files whose names datafactory itself gives (``shards/shard-NNNNN.*``,
``scenes/scene-NNNNN.*``, ``report/index.html``, the dataset card (``README.md``,
``preview.png``), ``audit/{density,visibility}.*``, ``export/{kubric,parquet,webdataset}``, the
index, the run state and the leftovers of interrupted writes of those): a user's own
file that happens to sit inside is kept. An OUT that is not ours and not empty is
refused, with or without ``--force``, before anything is written into it; so is an OUT
that is the working directory, one of its parents, the home directory or ``/``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from datafactory.config.registry import FORMATS
from datafactory.errors import OutDirError
from datafactory.io.location import Location, is_remote, remove_tree
from datafactory.io.rundir import INDEX, RUN_STATE, RunDir

LOCK = ".lock"
_INDEX, _STATE = re.escape(INDEX), re.escape(RUN_STATE)

OWNED: dict[str, tuple[str, ...]] = {
    # folder of OUT ('' = OUT itself) -> regular expressions of the names datafactory gives
    "": (
        _INDEX,
        _STATE,
        r"\.lock",
        rf"\.({_INDEX}|{_STATE})\.tmp-.*",
        r"README\.md",  # the dataset card (io/card.py) and its picture
        r"preview\.png",
        r"\.(README\.md|preview\.png)\.tmp-.*",
    ),
    "shards": (
        r"shard-\d{5}\.zarr",
        r"shard-\d{5}\.manifest\.json",
        r"\.shard-\d{5}\.(zarr|manifest\.json)\.tmp-.*",
    ),
    "scenes": (
        r"scene-\d{5}\.(npz|ply)",
        r"\.scene-\d{5}\.(npz|ply)\.tmp-.*",
        r"scene-\d{5}\.(tmp\.ply|npz\.tmp\.npz)",
    ),
    "report": (r"index\.html", r"\.index\.html\.tmp-.*"),
    "audit": (r"(density|visibility)\.(json|npz)", r"\.(density|visibility)\.(json|npz)\.tmp-.*"),
    # `datafactory export` without --out: a folder per format's name
    "export": tuple(re.escape(name) for name in FORMATS.names),
}


def _owned(folder: str, name: str) -> bool:
    return any(re.fullmatch(p, name) for p in OWNED[folder])


def is_ours(out: Location) -> bool:
    """True when ``OUT/run.json`` is a run state datafactory wrote."""
    return RunDir(out).is_ours()


def _dangerous(out: Path) -> str | None:
    """Why ``out`` must never be an OUT, or None."""
    if str(out).strip() == "" or str(out) == ".":
        return "it is empty or '.' (the working directory)"
    try:
        res = out.resolve()
        cwd = Path.cwd().resolve()
    except OSError as exc:  # a loop of links, or a vanished working directory
        return f"it cannot be resolved ({exc.strerror or exc})"
    if res == Path(res.anchor):
        return "it is the filesystem root"
    if res == cwd or res in cwd.parents:
        return "it is the working directory or one of its parents"
    home = os.environ.get("HOME")
    if home and res == Path(home).resolve():
        return "it is the home directory"
    return None


def check_out(out: Location, force: bool = False) -> None:
    """Refuse an OUT that datafactory must not write into. Writes nothing.

    Raises
    ------
    OutDirError
        ``out`` is dangerous (see module doc), a file, inside a file, or an existing
        non-empty folder that datafactory did not make.
    """
    if is_remote(out):  # an object store: no working directory, no files in the way
        _check_ours_or_empty(out, force)
        return
    out = Path(out)
    why = _dangerous(out)
    if why:
        raise OutDirError(
            f"--out {str(out)!r}: refused, {why}; give a folder of its own, e.g. out/NAME"
        )
    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            what = "is a file" if p == out else f"is inside {p}, which is a file"
            raise OutDirError(f"--out {out}: {what}; give a folder")
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutDirError(f"--out {out}: {existing} is not writable by this user")
    _check_ours_or_empty(out, force)


def _check_ours_or_empty(out: Location, force: bool) -> None:
    if not out.exists() or is_ours(out):
        return
    try:
        names = {p.name for p in out.iterdir()}
    except OSError as exc:
        raise OutDirError(f"--out {out}: cannot be read ({exc.strerror or exc})") from None
    if names - {LOCK}:
        verb = "--force never deletes files datafactory did not write; " if force else ""
        raise OutDirError(
            f"--out {out}: is not empty and was not made by datafactory (no run.json); "
            f"{verb}give a new or empty folder"
        )


def wipe(out: Location) -> list[Location]:
    """Remove what datafactory wrote into ``out`` (which must be ours); keep everything else.

    Returns the paths that were kept (not datafactory's), so the caller can say so.
    A folder is removed only when nothing is left in it.
    """
    if not is_ours(out):
        raise OutDirError(
            f"--out {out}: was not made by datafactory (no run.json); nothing removed"
        )
    kept: list[Location] = []
    for folder in OWNED:
        d = out / folder if folder else out
        if not d.is_dir():
            continue
        entries: list[Location] = list(d.iterdir())
        for p in sorted(entries, key=lambda q: q.name):
            if folder == "" and p.is_dir() and p.name in OWNED:
                continue  # walked as its own folder
            if not _owned(folder, p.name) or (not is_remote(p) and p.is_symlink()):
                kept.append(p)
            elif p.name in (RUN_STATE, LOCK):
                continue  # overwritten by the new run (run.json), held by this process (.lock)
            elif p.is_dir():
                remove_tree(p)
            else:
                p.unlink()
        if folder and not is_remote(d) and not any(d.iterdir()):
            d.rmdir()
    return kept
