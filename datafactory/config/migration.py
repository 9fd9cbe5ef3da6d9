"""The manifest's version, and the one migration its hash is taken through.

Version 1 is the first release's manifest. Version 2 (:data:`MANIFEST_VERSION`, today's)
added settings, each with a value at which it makes version 1's data, and changed the
default of one version-1 setting (:data:`SINCE_VERSION_1`). The manifest hash is taken of
the manifest written as version 1 (:func:`as_version_1`): a setting version 2 added is left
out where it makes version 1's data or changes nothing in this manifest, so an OUT made by
any earlier version from the same settings keeps its hash and resumes; a setting away from
version 1's value is kept, and gives a new hash (new data). docs/upgrading.md explains it
for users.

A new setting is one more :class:`Since` line here (at its default, a manifest keeps its
hash) and needs no new version; a new version is due only when a hash must change for
everyone (then this module gains the next migration, and the golden hashes in
``tests/test_manifest_hashes.py`` their new values).

Bottom layer: nothing here imports datafactory above ``config``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from datafactory.config.camera import CameraNoise

MANIFEST_VERSION = 2
"""The version of the manifest this code reads and writes."""


def _always(data: dict) -> bool:
    return True


@dataclass(frozen=True)
class Since:
    """A setting version 2 added, or (``added=False``) a version-1 setting whose default
    version 2 changed."""

    section: str
    """Its table, a dotted path for a nested one (``scenes.procedural``)."""
    key: str
    first: Any
    """The value (as resolved JSON: a tuple is a list) that makes version 1's data."""
    applies: Callable[[dict], bool] = _always
    """Whether the setting changes any data in this resolved manifest; where it does not,
    version 1 would not have had it (an added setting is left out; a changed default is
    written at ``first``)."""
    form: Callable[[Any], Any] | None = None
    """What of its value changes data, where it does (the settings of the noise models that
    are on); None: all of it."""
    added: bool = True
    new_default: Any = None
    """``added=False`` only: the new default, which means ``first`` where it applies not."""


def _files(data: dict) -> bool:
    return bool(data["scenes"].get("files"))


def _noise_on(data: dict) -> bool:
    return CameraNoise.model_validate(data["camera"]["noise"]).on


def _noise_form(value: dict) -> dict | None:
    return CameraNoise.model_validate(value).hashed()


SINCE_VERSION_1: tuple[Since, ...] = (
    # the z-buffer backend is the default since it was added: other bytes in the last
    # digits of depth, so a manifest that leaves it out has a new hash
    Since("render", "backend", "raycast"),
    Since("scenes", "allow_outside_paths", False),
    Since("scenes", "max_triangles", 5_000_000),
    Since("scenes", "draw", "cycle"),
    # the importer of textures and vertex colours; procedural scenes have no appearance
    Since("scenes", "appearance", "face", applies=_files),
    # glTF is y-up by its specification; procedural scenes are z-up whatever it says
    Since("scenes", "up_axis", "z", applies=_files, added=False, new_default="auto"),
    Since("poses", "body_radius_m", 0.0),
    Since("poses", "file", None),
    Since("poses", "file_sha256", None),
    Since("scenes.procedural", "storeys", [1, 1]),
    Since("scenes.procedural", "stair_width_m", 0.8),
    Since("scenes.procedural", "atrium_probability", 0.0),
    Since("scenes.procedural", "furniture_set", "basic"),
    Since("scenes.procedural", "photo_texture_probability", 0.0),
    Since("labels", "move_rule", "depth"),
    Since("labels", "count", "pixels"),
    Since("labels", "count_voxel_m", 0.2, applies=lambda d: d["labels"]["count"] == "voxels"),
    # version 1's 2D labels looked for the fallback anywhere in the image; 3D labels never
    # read the setting
    Since("labels", "fallback_2d", "image", applies=lambda d: d["labels"]["mode"] == "2d"),
    # every model off: the exact render, version 1's observation
    Since("camera", "noise", None, applies=_noise_on, form=_noise_form),
)
"""What version 2 added to or changed in version 1, one line a setting."""


def _table(data: dict, section: str) -> dict:
    """The table ``section`` (a dotted path: ``scenes.procedural``) of a resolved manifest."""
    for part in section.split("."):
        data = data[part]
    return data


def as_version_1(data: dict) -> dict:
    """The migration from version 2 to version 1: a resolved manifest (``model_dump(mode=
    "json")``, its hash-excluded sections already left out) as version 1 writes it.

    Every :data:`SINCE_VERSION_1` setting is judged on ``data`` as given: an added one is
    left out at its ``first`` value or where it applies not, and otherwise kept (in its
    ``form``); a changed default where it applies not is written at ``first``. ``data`` is
    not changed.
    """
    out = copy.deepcopy(data)
    for s in SINCE_VERSION_1:
        table = _table(out, s.section)
        if s.key not in table:
            continue
        value, applies = table[s.key], s.applies(data)
        if not s.added:
            if not applies and value == s.new_default:
                table[s.key] = s.first
        elif not applies or value == s.first:
            del table[s.key]
        elif s.form is not None:
            table[s.key] = s.form(value)
    return out
