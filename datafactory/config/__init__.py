"""Section models of the manifest that live in modules of their own (``[flights]``, ``[train]``), and
:func:`derive`, the one way to make a changed copy of a configuration.

Bottom layer: nothing here imports datafactory above ``errors``.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel

M = TypeVar("M", bound=BaseModel)


def derive(model: M, **changes: Any) -> M:
    """``model`` with ``changes``, validated as a manifest's section is (``model_copy(update=)``
    skips validation, so a changed copy could hold a value no manifest may).

    A dict given for a field that holds a model changes that model's fields, so nested
    changes read ``derive(man, labels={"enabled": False})``.
    """
    data = dict(model)  # its fields, by name
    for key, value in changes.items():
        if key not in data:
            raise TypeError(f"{type(model).__name__} has no field {key!r}")
        old = data[key]
        if isinstance(value, dict) and isinstance(old, BaseModel):
            value = derive(old, **value)
        data[key] = value
    return type(model).model_validate(data)
