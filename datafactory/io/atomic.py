"""Write-then-rename helpers: nothing half-written is ever visible under its final name.

Paths may be local or remote locations (:mod:`datafactory.io.location`): on an object
store a whole-object PUT is the atomic step instead of the rename.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path

import numpy as np

from datafactory.io.location import Location, is_remote, remove_tree, tmp_name, write_bytes_atomic


def write_json(path: Location, obj: object) -> None:
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    write_bytes_atomic(path, text.encode())


def write_npz(path: Location, arrays: dict[str, np.ndarray]) -> None:
    """Write an .npz atomically (temporary name, then rename; one PUT on an object store)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle
    write_bytes_atomic(path, buf.getvalue())


def replace_dir(tmp: Path, final: Path) -> None:
    """Move a finished local directory into place, removing a stale one first."""
    if final.exists():
        stale = tmp_name(final)
        os.replace(final, stale)
        shutil.rmtree(stale, ignore_errors=True)
    os.replace(tmp, final)


def remove_stale_tmp(folder: Location) -> int:
    """Delete leftovers of interrupted writes (``.NAME.tmp-*``). Returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.glob(".*.tmp-*"):
            if is_remote(p) or p.is_dir():
                remove_tree(p) if p.is_dir() else p.unlink(missing_ok=True)
            else:
                p.unlink(missing_ok=True)
            n += 1
    return n
