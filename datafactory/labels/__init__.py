"""Goto and Lookat labellers behind one protocol, and the registry keyed by ``[labels] method``.

A new labeller is one module implementing :class:`~datafactory.labels.base.Labeller`, an
:class:`Entry` of its fast implementation and the reference it is tested against (the same
class when there is only one), and one line in :data:`LABELLERS`
(:mod:`datafactory.config.registry`). The reference is used where the fast one cannot do
what is asked (``store_candidate_rgb``).
"""

from __future__ import annotations

from typing import NamedTuple

from datafactory.camera import Intrinsics, Pose
from datafactory.config.registry import LABELLERS
from datafactory.labels.base import LabelConfig, Labeller, SampleLabels
from datafactory.labels.base import label_sample as _label_sample
from datafactory.labels.geometric import Geometric, GeometricRender
from datafactory.labels.paint_fast import PaintFast
from datafactory.labels.paint_render import PaintRender
from datafactory.render.base import Renderer
from datafactory.types import F32, F64


class Entry(NamedTuple):
    fast: type
    reference: type


PAINT = Entry(PaintFast, PaintRender)
GEOMETRIC = Entry(Geometric, GeometricRender)


def labeller_for(cfg: LabelConfig, reference: bool = False) -> Labeller:
    """The labeller ``cfg`` asks for: the fast one, unless ``reference`` or it cannot store
    the candidate images ``[labels] store_candidate_rgb`` asks for."""
    entry: Entry = LABELLERS[cfg.labels.method]
    fast: Labeller = entry.fast()
    if reference or (cfg.labels.store_candidate_rgb and not fast.stores_candidate_rgb):
        ref: Labeller = entry.reference()
        return ref
    return fast


def label_sample(
    renderer: Renderer,
    intr: Intrinsics,
    depth_m: F32,
    pose: F64 | Pose,
    cfg: LabelConfig,
    reference: bool = False,
) -> SampleLabels:
    """Labels of one capture by the labeller ``cfg`` names (see :func:`labeller_for`)."""
    return _label_sample(labeller_for(cfg, reference), renderer, intr, depth_m, pose, cfg)


__all__ = [
    "LABELLERS",
    "Entry",
    "LabelConfig",
    "Labeller",
    "SampleLabels",
    "label_sample",
    "labeller_for",
]
