"""The one scene type every stage sees: triangles plus a per-face material table."""

from __future__ import annotations

import json
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np

from datafactory.errors import SceneError
from datafactory.types import F32, F64, I32, U8


class Pattern(IntEnum):
    """Procedural texture patterns, evaluated from world-space hit points."""

    FLAT_NOISE = 0  # base colour with a faint value noise (imported colours)
    CHECKER = 1
    STRIPES = 2
    NOISE = 3
    BRICK = 4
    GRAIN = 5


@dataclass(frozen=True)
class Materials:
    """M materials; a texel mixes ``color_a`` and ``color_b`` by a pattern.

    color_a, color_b : (M, 3) uint8 sRGB
    pattern : (M,) int32, :class:`Pattern`
    scale_m : (M,) float32, pattern period in metres
    seed : (M,) int32, per-material noise seed
    """

    color_a: U8
    color_b: U8
    pattern: I32
    scale_m: F32
    seed: I32

    def __len__(self) -> int:
        return int(self.pattern.shape[0])

    @classmethod
    def concat(cls, items: list[Materials]) -> Materials:
        return cls(
            np.concatenate([m.color_a for m in items]).astype(np.uint8),
            np.concatenate([m.color_b for m in items]).astype(np.uint8),
            np.concatenate([m.pattern for m in items]).astype(np.int32),
            np.concatenate([m.scale_m for m in items]).astype(np.float32),
            np.concatenate([m.seed for m in items]).astype(np.int32),
        )


@dataclass(frozen=True)
class SceneMesh:
    """A static scene.

    vertices : (V, 3) float64, metres, z up
    faces : (F, 3) int32, counter-clockwise seen from outside (normals point into free space)
    face_material : (F,) int32, index into ``materials``
    """

    vertices: F64
    faces: I32
    face_material: I32
    materials: Materials
    name: str = "scene"
    kind: str = "procedural"

    def __post_init__(self) -> None:
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise SceneError(f"scene {self.name!r}: faces must be (F, 3), got {self.faces.shape}")
        if len(self.faces) == 0:
            raise SceneError(f"scene {self.name!r} has no triangles")
        if self.face_material.shape != (len(self.faces),):
            raise SceneError(f"scene {self.name!r}: face_material must be (F,)")
        if self.face_material.max(initial=0) >= len(self.materials):
            raise SceneError(f"scene {self.name!r}: a face names a material that does not exist")

    @property
    def bounds(self) -> F64:
        """(2, 3) min and max corners, metres."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def save(self, path: Path) -> None:
        """Write ``path`` (.npz, exact arrays) atomically, plus a viewable ``.ply`` beside it."""
        from datafactory.io.atomic import tmp_name

        path = Path(path)
        tmp = tmp_name(path)
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                vertices=self.vertices,
                faces=self.faces,
                face_material=self.face_material,
                color_a=self.materials.color_a,
                color_b=self.materials.color_b,
                pattern=self.materials.pattern,
                scale_m=self.materials.scale_m,
                seed=self.materials.seed,
                meta=np.array(json.dumps({"name": self.name, "kind": self.kind})),
            )
        tmp.replace(path)
        self.save_ply(path.with_suffix(".ply"))

    def save_ply(self, path: Path) -> None:
        """A viewable ``.ply`` of the scene, written atomically; a failure is not an error
        (the .ply is a convenience; the .npz is the record)."""
        from datafactory.io.atomic import tmp_name

        tmp = tmp_name(Path(path))
        try:
            self.to_trimesh().export(str(tmp), file_type="ply")
            tmp.replace(path)
        except Exception:  # noqa: BLE001
            tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: Path) -> SceneMesh:
        try:
            z = np.load(Path(path), allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise SceneError(f"cannot read scene file {path}: {exc}") from exc
        meta = json.loads(str(z["meta"]))
        mats = Materials(z["color_a"], z["color_b"], z["pattern"], z["scale_m"], z["seed"])
        return cls(z["vertices"], z["faces"], z["face_material"], mats, meta["name"], meta["kind"])

    def to_trimesh(self):  # noqa: ANN201 - trimesh is optional at type level
        import trimesh

        colors = np.concatenate(
            [
                self.materials.color_a[self.face_material],
                np.full((len(self.faces), 1), 255, np.uint8),
            ],
            axis=1,
        )
        return trimesh.Trimesh(self.vertices, self.faces, face_colors=colors, process=False)

    @classmethod
    def merge(cls, parts: list[SceneMesh], name: str, kind: str) -> SceneMesh:
        verts, faces, fmat, mats = [], [], [], []
        v_off = m_off = 0
        for p in parts:
            verts.append(p.vertices)
            faces.append(p.faces + v_off)
            fmat.append(p.face_material + m_off)
            mats.append(p.materials)
            v_off += len(p.vertices)
            m_off += len(p.materials)
        return cls(
            np.concatenate(verts).astype(np.float64),
            np.concatenate(faces).astype(np.int32),
            np.concatenate(fmat).astype(np.int32),
            Materials.concat(mats),
            name,
            kind,
        )
