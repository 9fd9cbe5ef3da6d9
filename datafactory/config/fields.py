"""The strict field types and the base model every manifest section is built on.

Bottom layer: nothing here imports datafactory.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict

# Strict scalars: a TOML string, boolean or float is never coerced into an int (or a
# string into a float or a boolean); an int is accepted where a float is asked for.
# Every float must be finite (allow_inf_nan=False) and every count and size has an
# upper bound that the error message states.
Int = Annotated[int, Strict()]
Float = Annotated[float, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]


Fraction = Annotated[float, Strict(), Field(ge=0, le=1)]


class StrictModel(BaseModel):
    """A manifest table: unknown keys refused, frozen, every float finite."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, allow_inf_nan=False)
