"""How a page names a policy: a shipped model by its name, any other checkpoint by its path
relative to the working directory, so a table reads the same on every machine (``fly``
records the absolute path it resolved). The flights page and the recipes' pages both
name policies this way."""

from __future__ import annotations

from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[2] / "models"
"""The repository's shipped models (``datafactory.flights.policies.SHIPPED_MODELS``, not
imported: that module pulls in the whole flight stack)."""


def policy_label(name: str, root: Path | None = None) -> str:
    """A policy's name as a page shows it: a shipped model by its name (``model:NAME`` for
    ``models/NAME.safetensors``, as a recipe names it), any other model's checkpoint path
    relative to ``root`` (the working directory) where it lies under it."""
    prefix, sep, path = name.partition(":")
    if not sep or not path.startswith("/"):
        return name
    p = Path(path)
    if p.suffix == ".safetensors" and p.parent == SHIPPED:
        return f"{prefix}:{p.stem}"
    try:
        rel = Path(path).relative_to((root or Path.cwd()).resolve())
    except ValueError:
        return name
    return f"{prefix}:{rel}"
