"""Audits of a finished run, as pure functions of arrays and a renderer, and their registry.

A new audit is one module implementing :class:`~datafactory.audits.base.Audit` plus one
line in :data:`AUDITS` (:mod:`datafactory.config.registry`: name -> the audit's class); the driver (:func:`datafactory.run.run_audit`) does the reading,
the mapping over the executor and the writing.
"""

from __future__ import annotations

from datafactory.audits.base import Audit, AuditConfig
from datafactory.config.registry import AUDITS


def audit_for(name: str) -> Audit:
    """The audit ``name`` (a key of :data:`AUDITS`)."""
    audit: Audit = AUDITS[name]()
    return audit


__all__ = ["AUDITS", "Audit", "AuditConfig", "audit_for"]
