"""The run manifest: a TOML file validated by a strict pydantic schema.

Every constant of the GoToNet paper is a setting here, with the paper's value
as its default. Unknown keys are refused (a typo must never be silently
ignored, as Kubric's flags are). The larger sections' models live in
``datafactory/config/`` (``scenes``, ``camera``, ``labels``, ``flights``, ``train``) and are
re-exported here; the manifest's version and the migration its hash is taken through are
:mod:`datafactory.config.migration`'s.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

from pydantic import BaseModel, Field, Strict, ValidationError, model_validator
from pydantic_core import ErrorDetails

from datafactory.config import derive
from datafactory.config.camera import CameraNoise, CameraSection
from datafactory.config.fields import Float, Str, StrictModel
from datafactory.config.flights import FlightsSection
from datafactory.config.labels import LabelsSection
from datafactory.config.migration import MANIFEST_VERSION, as_version_1
from datafactory.config.registry import BACKENDS
from datafactory.config.scenes import ProceduralConfig, ScenesSection
from datafactory.config.train import TrainSection
from datafactory.errors import ManifestError

__all__ = [
    "HASH_EXCLUDED_SECTIONS",
    "MANIFEST_VERSION",
    "MAX_SEED",
    "MESH_SUFFIXES",
    "AuditSection",
    "CameraNoise",
    "CameraSection",
    "LabelsSection",
    "Manifest",
    "PosesSection",
    "ProceduralConfig",
    "RenderSection",
    "RunSection",
    "ScenesSection",
    "load_manifest",
    "parse_manifest",
]

if TYPE_CHECKING:
    BackendName = str
else:  # the registry's names, not restated
    BackendName = BACKENDS.literal()
MAX_SEED = 2**63 - 1


class RunSection(StrictModel):
    name: Annotated[
        str, Strict(), Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9._-]+$")
    ] = "run"
    seed: Annotated[int, Strict(), Field(ge=0, le=MAX_SEED)] = 0
    shards: Annotated[int, Strict(), Field(ge=1, le=1_000_000)] = 1
    samples_per_shard: Annotated[int, Strict(), Field(ge=1, le=100_000)] = 16
    total_samples: Annotated[int, Strict(), Field(ge=1, le=100_000_000)] | None = None
    """When set, the run makes exactly this many samples: ``shards`` becomes
    ceil(total / samples_per_shard) and the last shard holds the remainder."""

    @model_validator(mode="after")
    def _total(self) -> RunSection:
        if self.total_samples is not None:
            n = -(-self.total_samples // self.samples_per_shard)
            object.__setattr__(self, "shards", n)
        return self

    def samples_in_shard(self, shard_id: int) -> int:
        if self.total_samples is None or shard_id < self.shards - 1:
            return self.samples_per_shard
        return self.total_samples - self.samples_per_shard * (self.shards - 1)

    @property
    def samples(self) -> int:
        return (
            self.total_samples
            if self.total_samples is not None
            else self.shards * self.samples_per_shard
        )


class PosesSection(StrictModel):
    clearance_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.3
    pitch_deg: tuple[Float, Float] = (-15.0, 15.0)
    roll_deg: tuple[Float, Float] = (-5.0, 5.0)
    max_attempts: Annotated[int, Strict(), Field(ge=1, le=10_000_000)] = 20000
    """Rejected draws allowed per shard before the scene is declared unusable."""
    body_radius_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """A pose is also at least this far from every surface: a sphere body of this radius
    around it is free (:func:`datafactory.stages.poses.body_clear`, the check a pybullet
    flight's start passes with ``[flights] drone_radius_m``). 0 = a point camera; a value up
    to ``clearance_m`` changes no pose."""
    file: Str | None = None
    """A poses file (:mod:`datafactory.posefile`, relative to the manifest; written by
    ``datafactory poses`` from flights): every shard takes its poses from it instead of
    drawing them, and no clearance, pitch or roll bound applies. Its scenes must be this
    manifest's (``[run] seed`` and ``[scenes]``)."""
    file_sha256: Str | None = None
    """The sha256 of ``file``: filled in when the manifest is read (a value written here must
    match, so a manifest can pin the file it was made from). It enters the hash, so a
    changed file is a different dataset."""

    @property
    def free_m(self) -> float:
        """The distance (metres) a pose keeps from every surface: the clearance, or the
        body's radius when that is larger."""
        return max(self.clearance_m, self.body_radius_m)

    def with_body(self, radius_m: float) -> PosesSection:
        """These settings for a body of ``radius_m`` (the larger of it and
        ``body_radius_m``); ``self`` when that changes nothing."""
        if radius_m <= self.body_radius_m:
            return self
        return derive(self, body_radius_m=float(radius_m))

    @model_validator(mode="after")
    def _bounds(self) -> PosesSection:
        for key in ("pitch_deg", "roll_deg"):
            lo, hi = getattr(self, key)
            if not (-90 < lo <= hi < 90):
                raise ValueError(f"{key} = [{lo}, {hi}]: need -90 < min <= max < 90")
        return self


class AuditSection(StrictModel):
    density_samples: Annotated[int, Strict(), Field(ge=0, le=10_000_000)] = 16
    """Samples per run for the dense (9x9) versus sparse (3x3) audit; the paper used 1183."""
    dense_k: Annotated[int, Strict(), Field(ge=1, le=32)] = 9
    visibility_tolerance_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.03
    visibility_tolerance_rel: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.01


class RenderSection(StrictModel):
    backend: BackendName = "raster"
    """A key of :data:`datafactory.config.registry.BACKENDS` (the choices are its names): ``raster`` (numba z-buffer views, other
    queries by the ray caster; the default, chosen by ``datafactory bench``) or ``raycast``
    (open3d / Embree for everything: the exact reference, and the first release's bytes)."""
    threads: Annotated[int, Strict(), Field(ge=0, le=1024)] = 0
    """Ray-cast threads per worker; 0 = one per core in-process, 1 inside a cluster."""


HASH_EXCLUDED_SECTIONS: tuple[str, ...] = ("train", "flights")
"""Sections that configure work done *with* a finished dataset (not the dataset itself):
never part of the manifest hash, so changing them never invalidates shards."""


class Manifest(StrictModel):
    run: RunSection = Field(default_factory=RunSection)
    scenes: ScenesSection = Field(default_factory=ScenesSection)
    camera: CameraSection = Field(default_factory=CameraSection)
    poses: PosesSection = Field(default_factory=PosesSection)
    labels: LabelsSection = Field(default_factory=LabelsSection)
    audit: AuditSection = Field(default_factory=AuditSection)
    render: RenderSection = Field(default_factory=RenderSection)
    flights: FlightsSection = Field(default_factory=FlightsSection)
    train: TrainSection = Field(default_factory=TrainSection)

    def resolved(self) -> dict:
        return self.model_dump(mode="json")

    def hash(self) -> str:
        """sha256 of the canonical JSON of the resolved manifest (file paths as written)
        without :data:`HASH_EXCLUDED_SECTIONS`, written as version 1 of the manifest
        (:func:`datafactory.config.migration.as_version_1`: a setting added since is left
        out where it makes version 1's data), so every OUT made since keeps its hash."""
        data = self.resolved()
        for section in HASH_EXCLUDED_SECTIONS:
            data.pop(section, None)
        blob = json.dumps(as_version_1(data), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()


def _loc(loc: tuple) -> str:
    parts = [str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-"))]
    if not parts:
        return "(top level)"
    head, rest = parts[0], parts[1:]
    if not rest:
        return head
    key = ".".join(p if not p.isdigit() else f"[{p}]" for p in rest).replace(".[", "[")
    return f"[{head}].{key}"


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The section model at ``loc`` (``()`` is the whole manifest), or None past one."""
    model: type[BaseModel] = Manifest
    for part in loc:
        field = model.model_fields.get(str(part))
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return model


def _allowed_keys(loc: tuple) -> list[str]:
    model: type[BaseModel] = Manifest
    for part in loc:
        field = model.model_fields.get(str(part))
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            break
        model = ann
    return sorted(model.model_fields)


def _sections(model: type[BaseModel] = Manifest, at: tuple[str, ...] = ()):
    """Every table of the manifest with its model: ``(("scenes", "procedural"), model)``."""
    yield at, model
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _sections(ann, (*at, name))


def _unknown(loc: tuple, value: object) -> str:
    """An unknown key or table, with the nearest accepted name (difflib) or the table the
    key belongs to."""
    import difflib

    *table, name = (str(p) for p in loc)
    allowed = _allowed_keys(tuple(table))
    is_table = isinstance(value, dict)
    what = "unknown section" if not table else ("unknown table" if is_table else "unknown key")
    where = f"[{'.'.join((*table, name))}]" if is_table or not table else _loc(loc)
    near = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
    if near:
        hint = f"[{'.'.join((*table, near[0]))}]" if is_table or not table else near[0]
        return f"{where}: {what}; did you mean {hint}?"
    homes = [f"[{'.'.join(t)}]" for t, m in _sections() if t and name in m.model_fields]
    if homes and not is_table:
        return f"{where}: {what}; {name} belongs in {' or '.join(homes)}"
    return f"{where}: {what}; accepted {'sections' if not table else 'keys here'}: " + ", ".join(
        allowed
    )


def _is_pair(loc: tuple) -> bool:
    """Whether the setting at ``loc`` is a (min, max) pair (a two-element tuple)."""
    import typing

    model = _model_at(tuple(loc[:-1]))
    field = model.model_fields.get(str(loc[-1])) if model is not None and loc else None
    ann = field.annotation if field is not None else None
    return typing.get_origin(ann) is tuple and len(typing.get_args(ann)) == 2


def _describe(err: ErrorDetails) -> str:
    loc = _loc(err["loc"])
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        return _unknown(_plain(err["loc"]), err.get("input"))
    if err["type"] == "value_error":
        return f"{loc}: {msg.removeprefix('Value error, ')}"
    val = err.get("input")
    shown = (
        json.dumps(val) if isinstance(val, str | int | float | bool | list | None) else repr(val)
    )
    if len(shown) > 60:
        shown = shown[:57] + "..."
    if err["type"] in ("tuple_type", "too_short", "too_long") and _is_pair(_plain(err["loc"])):
        msg = "a list [min, max] is wanted"
    return f"{loc} = {shown}: {msg}"


def _plain(loc: tuple) -> tuple:
    """A pydantic error location without its validator tags (``function-after[...]``)."""
    return tuple(p for p in loc if not (isinstance(p, str) and p.startswith("function-")))


def _where(err: ErrorDetails, places: dict) -> tuple[int, int] | None:
    """(line, column) of the offending key (or its value) in the TOML text."""
    from datafactory.tomlpos import place_of

    loc = _plain(err["loc"])
    found = None
    if err["type"] == "value_error":  # a table's validator names its key first
        first = err["msg"].removeprefix("Value error, ").split(" ", 1)[0]
        found = place_of(places, (*loc, first)) if (*loc, first) in places else None
    found = found or place_of(places, loc)
    if found is None:
        return None
    place, exact = found
    use_value = exact and err["type"] != "extra_forbidden"
    return place.line, place.value_col if use_value else place.key_col


def parse_manifest(data: dict, source: str = "<manifest>", text: str | None = None) -> Manifest:
    """Validate a manifest's table. ``text``, the TOML it was read from, lets each problem
    name its line and column; a :class:`ManifestError` lists every problem in ``problems``
    (one line each) and joins them with "; " in its message."""
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        from datafactory.tomlpos import key_places

        places = key_places(text) if text is not None else {}
        found = sorted(  # in the order of the file; those without a place last
            ((_where(e, places) or (1 << 30, 0), _describe(e)) for e in exc.errors()),
            key=lambda f: f[0],
        )
        problems = [
            (f"line {line}, column {col}: " if line < 1 << 30 else "") + what
            for (line, col), what in found
        ]
        raise ManifestError(
            f"{source}: " + "; ".join(problems), tuple(f"{source}: {p}" for p in problems)
        ) from None


MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".off", ".ply", ".stl")
"""What a directory in ``[scenes] files`` contributes: files with these suffixes."""


def _scene_paths(base: Path, entry: str, where: str) -> list[Path]:
    """The resolved files of one ``[scenes] files`` entry: a file, a glob (sorted) or a
    directory (its mesh files, recursively, sorted)."""
    import glob

    p = base / entry
    if any(c in entry for c in "*?["):
        hits = sorted(
            Path(h).resolve() for h in glob.glob(str(p), recursive=True) if Path(h).is_file()
        )
        if not hits:
            raise ManifestError(f"{where}: the glob matches no file (looked in {base.resolve()})")
        return hits
    if p.is_dir():
        hits = sorted(
            q.resolve() for q in p.rglob("*") if q.is_file() and q.suffix.lower() in MESH_SUFFIXES
        )
        if not hits:
            raise ManifestError(
                f"{where}: the directory {p.resolve()} holds no mesh file "
                f"({', '.join(MESH_SUFFIXES)})"
            )
        return hits
    return [p.resolve()]


def load_manifest(path: Path | str, check_files: bool = True) -> Manifest:
    """Read and validate a manifest; scene file paths become absolute (relative to it)."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: manifest file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ManifestError(
            f"{path}: not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x}); "
            "a manifest is a TOML file in UTF-8"
        ) from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(f"{path}: not valid TOML: {exc}") from None
    man = parse_manifest(data, str(path), text)
    if man.scenes.files:
        resolved = []
        roots = (path.parent.resolve(), Path.cwd().resolve())
        for i, f in enumerate(man.scenes.files):
            where = f"{path}: [scenes].files[{i}] = {json.dumps(f)}"
            for p in _scene_paths(path.parent, f, where):
                if not man.scenes.allow_outside_paths and not any(
                    p.is_relative_to(r) for r in roots
                ):
                    raise ManifestError(
                        f"{where}: resolves to {p}, outside the manifest's folder and the "
                        "working directory; move the file, or set [scenes] allow_outside_paths = true"
                    )
                if check_files and not p.is_file():
                    raise ManifestError(
                        f"{where}: no such file (looked for {p}); paths are relative to the manifest"
                    )
                resolved.append(str(p))
        man = derive(man, scenes={"files": resolved})
    if man.poses.file is not None:
        man = _with_pose_file(man, path, check_files)
    return man


def _with_pose_file(man: Manifest, path: Path, check_files: bool) -> Manifest:
    """``man`` with ``[poses] file`` made absolute and its sha256 filled in, after checking
    that the file is a poses file of this manifest's scenes."""
    from datafactory.posefile import check_against, file_sha256, read_pose_file

    assert man.poses.file is not None
    p = Path(man.poses.file).expanduser()
    p = (p if p.is_absolute() else path.parent / p).resolve()
    where = f"{path}: [poses].file = {json.dumps(man.poses.file)}"
    if not p.is_file():
        if not check_files:
            return derive(man, poses={"file": str(p)})
        raise ManifestError(
            f"{where}: no such file (looked for {p}); paths are relative to the manifest"
        )
    sha = file_sha256(p)
    if man.poses.file_sha256 is not None and man.poses.file_sha256 != sha:
        raise ManifestError(
            f"{where}: its sha256 is {sha[:12]}..., not the {man.poses.file_sha256[:12]}... "
            "[poses].file_sha256 pins; the file changed"
        )
    pf = read_pose_file(p)
    sc = man.scenes.model_dump(mode="json")
    check_against(pf, man.run.seed, sc, man.scenes.n_scenes, where)
    return derive(man, poses={"file": str(p), "file_sha256": sha})
