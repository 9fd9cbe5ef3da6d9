"""Where a run lives: a local folder, or an fsspec URL (``s3://bucket/run``) for clusters
without a shared filesystem.

Everything that touches OUT goes through a *location*: a :class:`pathlib.Path` for a local
folder, a :class:`upath.UPath` (universal-pathlib, the pathlib API over fsspec) for a URL,
so the same code reads and writes both. What differs is said here once:

- atomic writes: locally a temporary name, fsync and ``os.replace``; on an object store a
  single PUT, which is atomic by itself (a reader sees the old object or the whole new
  one, never a part), so no temporary key is left by a kill;
- a shard's Zarr group: locally written under a temporary name and renamed; on an object
  store written in place, after its manifest (the completion marker) was deleted, since
  object stores cannot rename a prefix;
- no advisory lock on an object store (see :class:`datafactory.io.lock.RunLock`).

Credentials and the endpoint come from the usual environment (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL`` for an S3-compatible server such as
MinIO).
"""

from __future__ import annotations

import io
import os
import shutil
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

from typing_extensions import TypeIs

from datafactory.errors import OutDirError

if TYPE_CHECKING:
    from upath import UPath

    Location: TypeAlias = Path | UPath
else:
    Location = Path
    UPath = object


def is_url(s: str | os.PathLike[str]) -> bool:
    return "://" in str(s)


def as_location(s: str | os.PathLike[str] | Location) -> Location:
    """``s`` as a location: a URL becomes a UPath, anything else a local Path."""
    if isinstance(s, Path):
        return s
    if not is_url(str(s)):
        return Path(str(s))
    try:
        from upath import UPath
    except ImportError as exc:  # pragma: no cover - a dependency of the s3 extra
        raise OutDirError(
            f"{s}: a URL needs universal-pathlib and fsspec: pip install 'datafactory[s3]'"
        ) from exc
    if isinstance(s, UPath):
        return s
    try:
        return UPath(str(s))
    except (ImportError, ValueError) as exc:
        raise OutDirError(f"{s}: cannot open this URL ({exc}); for s3:// install s3fs") from None


def is_remote(loc: Location) -> TypeIs[UPath]:
    """True for a URL location (narrows ``loc`` to UPath, or to Path when false)."""
    return not isinstance(loc, Path) and is_url(str(loc))


def absolute(loc: Location) -> Location:
    """``loc`` named so that another process (a worker elsewhere) finds it: a local path
    resolved against this working directory; a URL as it is."""
    return loc if is_remote(loc) else Path(loc).resolve()


P = TypeVar("P", bound=Path)


def tmp_name(final: P) -> P:
    """Where ``final`` is written before it is renamed into place (``.NAME.tmp-PID-RANDOM``)."""
    return final.with_name(f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def write_bytes_atomic(path: Location, data: bytes) -> None:
    """``path`` holds ``data`` completely or not at all, whatever kills the writer."""
    if is_remote(path):
        path.write_bytes(data)
        return
    tmp = tmp_name(Path(path))
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def remove_tree(path: Location) -> None:
    """Delete a folder (or prefix) and everything in it; nothing if it does not exist."""
    if is_remote(path):
        if path.exists():
            path.fs.rm(path.path, recursive=True)
        return
    shutil.rmtree(path, ignore_errors=True)


def zarr_store(path: Location, read_only: bool = True) -> Any:
    """What ``zarr.open_group(store=...)`` takes for this location."""
    if not is_remote(path):
        return str(path)
    from zarr.storage import FsspecStore

    # from_url makes zarr its own asynchronous filesystem: the UPath's synchronous one runs
    # on another event loop.
    return FsspecStore.from_url(
        str(path), storage_options=dict(path.storage_options) or None, read_only=read_only
    )


def read_npz(path: Location) -> Any:
    """``np.load`` of an .npz at this location (read whole: remote files are not seekable)."""
    import numpy as np

    if not is_remote(path):
        return np.load(Path(path), allow_pickle=False)
    return np.load(io.BytesIO(path.read_bytes()), allow_pickle=False)


def version_key(path: Location) -> tuple:
    """What changes when the file at ``path`` is written again (a cache key)."""
    if not is_remote(path):
        st = Path(path).stat()
        return (st.st_mtime_ns, st.st_size)
    info = path.fs.info(path.path)
    return (str(info.get("ETag", info.get("LastModified", ""))), int(info.get("size", 0)))


def local_copy(path: Location) -> Path:
    """A local file with the bytes of ``path``: itself when local; for a URL, a copy in a
    per-process cache folder, fetched again when the object changes (:func:`version_key`)."""
    if not is_remote(path):
        return path
    import hashlib
    import tempfile

    key = hashlib.sha256(f"{path}|{version_key(path)}".encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"datafactory-cache-{os.getpid()}"
    local = folder / f"{key}-{path.name}"
    if not local.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(local, path.read_bytes())
    return local
