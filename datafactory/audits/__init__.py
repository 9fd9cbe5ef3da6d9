"""Audits of a finished run, as pure functions of arrays and a renderer, and their registry.

A new audit is one module implementing :class:`~datafactory.audits.base.Audit` plus one
line in :data:`AUDITS`; the driver (:func:`datafactory.run.run_audit`) does the reading,
the mapping over the executor and the writing.
"""

from __future__ import annotations

from datafactory.audits.base import Audit, AuditConfig
from datafactory.audits.density import Density
from datafactory.audits.visibility import Visibility

AUDITS: dict[str, Audit] = {
    "density": Density(),  # the paper's dense (9x9 argmax) vs sparse (3x3 weighted) labels
    "visibility": Visibility(),  # paint-based unseen masks vs exact geometric visibility
}
"""``datafactory audit NAME`` -> the audit; a run makes them all, in this order."""

__all__ = ["AUDITS", "Audit", "AuditConfig"]
