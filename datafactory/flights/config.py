"""``[flights]``'s model lives with the manifest's sections, in
:mod:`datafactory.config.flights`; this name is kept for the modules and tests that import it
from here."""

from __future__ import annotations

from datafactory.config.flights import BUILTIN_POLICIES, FlightsSection, Mode

__all__ = ["BUILTIN_POLICIES", "FlightsSection", "Mode"]
