"""Reading local weights files safely: what :mod:`datafactory.train.pretrained` and
:mod:`datafactory.train.encoders` share (below both, so neither imports the other's nets).

A ``.pt``/``.pth`` file is read with ``torch.load(weights_only=True)`` only: no pickled
code runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from datafactory.errors import DatafactoryError


class WeightsError(DatafactoryError):
    """A local weights file that cannot be read or does not fit the net it is for."""


def read_state_file(path: str | Path) -> Any:
    """``torch.load`` of a local file with ``weights_only=True`` (no pickled code), or
    one :class:`WeightsError` line (missing, truncated, not a torch file)."""
    p = Path(path)
    if not p.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file: say which
        first = (str(exc).strip().splitlines() or [""])[0][:120]
        raise WeightsError(
            f"{p}: cannot be read as a torch state dict (truncated, or not a torch.save "
            f"file): {type(exc).__name__}: {first}"
        ) from None


def is_state_dict(obj: Any) -> bool:
    """A plain ``{name: tensor}`` dict (a torchvision file), not one of our model files."""
    return (
        isinstance(obj, dict)
        and bool(obj)
        and all(isinstance(k, str) and isinstance(v, Tensor) for k, v in obj.items())
    )
