"""Write-then-rename helpers: nothing half-written is ever visible under its final name."""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

import numpy as np


def tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def write_json(path: Path, obj: object) -> None:
    path = Path(path)
    tmp = tmp_name(path)
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=True)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an .npz atomically (temporary name, then rename)."""
    path = Path(path)
    tmp = tmp_name(path)
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def replace_dir(tmp: Path, final: Path) -> None:
    """Move a finished directory into place, removing a stale one first."""
    if final.exists():
        stale = tmp_name(final)
        os.replace(final, stale)
        shutil.rmtree(stale, ignore_errors=True)
    os.replace(tmp, final)


def remove_stale_tmp(folder: Path) -> int:
    """Delete leftovers of interrupted writes (``.NAME.tmp-*``). Returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.glob(".*.tmp-*"):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            n += 1
    return n
