"""``datafactory export DIR --to FORMAT``: a finished run in another library's format.

A format is one module with an ``EXPORTER`` (:class:`~datafactory.export.base.Exporter`)
plus one line in :data:`FORMATS`; the CLI's accepted values come from it. The driver,
resume and completion markers are :func:`~datafactory.export.base.export_run`'s.
"""

from __future__ import annotations

import importlib

from datafactory.errors import DatafactoryError
from datafactory.export.base import Exporter, export_run

FORMATS: dict[str, str] = {
    "kubric": "datafactory.export.kubric",  # a folder per sample: PNGs + metadata.json
    "parquet": "datafactory.export.parquet",  # HF datasets: images as Image features
    "webdataset": "datafactory.export.webdataset",  # tar shards of key.ext files
}
"""Format name -> the module that holds its ``EXPORTER``."""


def get_exporter(name: str) -> Exporter:
    """The exporter of format ``name``; a one-line error naming the accepted formats."""
    if name not in FORMATS:
        raise DatafactoryError(
            f"--to {name!r}: not an export format; accepted: {', '.join(sorted(FORMATS))}"
        )
    return importlib.import_module(FORMATS[name]).EXPORTER


__all__ = ["FORMATS", "Exporter", "export_run", "get_exporter"]
