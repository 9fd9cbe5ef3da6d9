"""One run at a time per output directory (an advisory lock held for the run)."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import TextIO

from datafactory.errors import RunLockedError
from datafactory.io.location import Location, as_location, is_remote


class RunLock:
    """``fcntl.flock`` on ``OUT/.lock``: released by the kernel even when the process is killed.

    An object store has no advisory locks: for an OUT there (a URL) this holds nothing,
    and the README says not to start two runs on one URL at once.
    """

    def __init__(self, out: Location | str) -> None:
        out = as_location(out)
        self.remote = is_remote(out)
        self.path = Path() if self.remote else Path(str(out)) / ".lock"
        self._fh: TextIO | None = None

    def __enter__(self) -> RunLock:
        if self.remote:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise RunLockedError(
                f"{self.path.parent}: another run is writing here ({holder}); "
                "wait for it to finish or use another --out"
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}")
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None
