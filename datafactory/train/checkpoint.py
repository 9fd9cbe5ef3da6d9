"""Checkpoints and model files, written atomically (a temporary name, then a rename).

``OUT/checkpoints/last.pt`` holds everything a resume needs (weights, optimiser
momentum, RNG states, the history); ``OUT/model.pt`` only what inference needs (the size,
the depth range and the weights), which :class:`datafactory.train.policy.ModelPolicy`
and ``[train] depth_weights`` / ``pixel_weights`` read. Both load with
``weights_only=True``: plain containers and tensors, no pickled code.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from datafactory.errors import ShardError
from datafactory.io.atomic import tmp_name

MODEL_FORMAT = "datafactory-gotonet-1"


def save_atomic(obj: dict[str, Any], path: Path) -> None:
    """``torch.save`` to a temporary name in the same folder, fsync, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(path)
    try:
        with open(tmp, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_file(path: str | Path) -> dict[str, Any]:
    """A checkpoint or model file (``OUT`` of ``datafactory train`` means its model.pt)."""
    p = Path(path)
    if p.is_dir():
        p = p / "model.pt"
    if not p.is_file():
        raise ShardError(f"{path}: no such model file (a train OUT's model.pt, or a .pt file)")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # a foreign or truncated file: say which
        raise ShardError(f"{p}: not a datafactory model file ({type(exc).__name__})") from None
    return check_record(obj, p)


def check_record(obj: Any, path: str | Path) -> dict[str, Any]:
    """``obj`` if it is one of our model or checkpoint files, else one clear error."""
    if not isinstance(obj, dict) or obj.get("format") != MODEL_FORMAT:
        raise ShardError(f"{path}: not a datafactory model file (format {MODEL_FORMAT} expected)")
    return obj


def net_state(rec: dict[str, Any], key: str) -> dict[str, Any] | None:
    """The ``depth_net`` or ``pixel_net`` weights of a model file, or of a checkpoint
    (whose ``model`` holds both, prefixed); None when it has none."""
    if rec.get(key) is not None:
        return rec[key]
    model = rec.get("model")
    if model is None:
        return None
    prefix = f"{key}."
    return {k[len(prefix) :]: v for k, v in model.items() if k.startswith(prefix)} or None
