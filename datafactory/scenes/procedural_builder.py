"""The geometry a procedural scene is made of: trimesh parts collected per material
(:class:`Builder`), so one material is shared by many parts."""

from __future__ import annotations

import numpy as np
import trimesh

from datafactory.scenes.materials import PHOTO_KINDS, photo_material, random_material
from datafactory.scenes.mesh import Materials, SceneMesh

CYLINDER_SECTIONS = 16


class Builder:
    """Collects trimesh parts per material, so a material is shared by many parts."""

    def __init__(
        self, rng: np.random.Generator, red_threshold: float, photo_probability: float = 0.0
    ) -> None:
        self.rng = rng
        self.red_threshold = red_threshold
        self.photo_probability = photo_probability
        self.materials: list[Materials] = []
        self.parts: list[list[trimesh.Trimesh]] = []
        self.kinds: list[str] = []

    def material(self, kind: str) -> int:
        mat = random_material(self.rng, kind, self.red_threshold)
        if self.photo_probability > 0 and kind in PHOTO_KINDS:
            # drawn only when photos are on, so the default draws what it always drew
            if self.rng.random() < self.photo_probability:
                mat = photo_material(self.rng, kind, mat)
        self.materials.append(mat)
        self.parts.append([])
        self.kinds.append(kind)
        return len(self.materials) - 1

    def mark(self) -> list[int]:
        """How many parts each material has now (for :meth:`shift_since`)."""
        return [len(p) for p in self.parts]

    def shift_since(self, mark: list[int], dz: float) -> None:
        """Move every part added since ``mark`` up by ``dz`` metres."""
        for i, parts in enumerate(self.parts):
            for part in parts[mark[i] if i < len(mark) else 0 :]:
                part.apply_translation((0.0, 0.0, dz))

    def box(
        self,
        mat: int,
        lo: tuple[float, float, float],
        hi: tuple[float, float, float],
        T: np.ndarray | None = None,
    ) -> None:
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
        if np.any(hi_a - lo_a <= 1e-6):
            return
        M = trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
        if T is not None:
            M = T @ M
        self.parts[mat].append(trimesh.creation.box(extents=hi_a - lo_a, transform=M))

    def cylinder(self, mat: int, radius: float, z0: float, z1: float, T: np.ndarray) -> None:
        M = T @ trimesh.transformations.translation_matrix((0, 0, (z0 + z1) / 2))
        self.parts[mat].append(
            trimesh.creation.cylinder(
                radius=radius, height=z1 - z0, sections=CYLINDER_SECTIONS, transform=M
            )
        )

    def scene(self, name: str) -> SceneMesh:
        out = []
        for mats, parts in zip(self.materials, self.parts, strict=True):
            if not parts:
                continue
            verts, faces, off = [], [], 0
            for p in parts:
                verts.append(np.asarray(p.vertices, np.float64))
                faces.append(np.asarray(p.faces, np.int64) + off)
                off += len(p.vertices)
            f = np.concatenate(faces).astype(np.int32)
            out.append(SceneMesh(np.concatenate(verts), f, np.zeros(len(f), np.int32), mats, name))
        return SceneMesh.merge(out, name=name, kind="procedural")
