"""What every audit shares: the protocol, its inputs and summary statistics.

An audit is a pure function of one capture and a renderer (a row per sample) plus a pure
summary of the rows; it opens no file and knows no executor. The driver
(:func:`datafactory.run.run_audit`) reads the run, maps samples over the executor in
chunks, and writes ``audit/NAME.npz`` and ``audit/NAME.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.labels import LabelConfig
from datafactory.manifest import AuditSection, Manifest
from datafactory.render.base import Renderer
from datafactory.types import F32


@dataclass(frozen=True)
class AuditConfig:
    """What the audits read from a manifest: labelling and ``[audit]``."""

    labels: LabelConfig
    audit: AuditSection

    @staticmethod
    def of(man: Manifest) -> AuditConfig:
        return AuditConfig(LabelConfig.of(man), man.audit)


class Audit(Protocol):
    """One audit: a row per sample, then the arrays and summary of all rows."""

    def sample(
        self, renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose, cfg: AuditConfig
    ) -> dict:
        """The row of one capture (``depth_m``, ``pose``)."""
        ...

    def summarise(
        self, rows: list[dict], idx: list[int], intr: Intrinsics, cfg: AuditConfig
    ) -> tuple[dict[str, np.ndarray], dict]:
        """Per-sample arrays (for ``NAME.npz``) and the JSON summary of the rows of samples ``idx``."""
        ...

    def table(self, summary: dict) -> str:
        """The summary as Markdown, for the terminal and the README."""
        ...


def stats(x: np.ndarray) -> dict[str, float | None]:
    """mean, std, median, max and n of a sample (None when empty)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"mean": None, "std": None, "median": None, "max": None, "n": 0}
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "median": float(np.median(x)),
        "max": float(x.max()),
        "n": int(x.size),
    }


def ratio(a: float, b: float) -> float:
    return float(a / b) if b > 0 else 1.0
