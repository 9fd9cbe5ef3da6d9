"""``[train]``'s model lives with the manifest's sections, in :mod:`datafactory.config.train`;
this name is kept for the training modules and tests that import it from here."""

from __future__ import annotations

from datafactory.config.train import DepthSource, SizeName, Stages, TrainSection

__all__ = ["DepthSource", "SizeName", "Stages", "TrainSection"]
