"""``datafactory export DIR --to FORMAT``: a finished run in another library's format.

A format is one module with an ``EXPORTER`` (:class:`~datafactory.export.base.Exporter`)
plus one line in :data:`~datafactory.config.registry.FORMATS` (re-exported here); the
CLI's accepted values come from it. The driver,
resume and completion markers are :func:`~datafactory.export.base.export_run`'s.
"""

from __future__ import annotations

from datafactory.config.registry import FORMATS
from datafactory.errors import DatafactoryError
from datafactory.export.base import Exporter, export_run


def get_exporter(name: str) -> Exporter:
    """The exporter of format ``name``; a one-line error naming the accepted formats."""
    if name not in FORMATS:
        raise DatafactoryError(
            f"--to {name!r}: not an export format; accepted: {', '.join(sorted(FORMATS))}"
        )
    return FORMATS[name]


__all__ = ["FORMATS", "Exporter", "export_run", "get_exporter"]
