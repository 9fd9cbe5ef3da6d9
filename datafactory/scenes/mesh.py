"""The one scene type every stage sees: triangles plus a per-face material table.

Imported scenes may also carry per-vertex texture coordinates, per-vertex colours and
image textures (mip pyramids, :class:`Texture`); a material with the
:attr:`Pattern.SURFACE` pattern shows them (``color_a`` x texel x vertex colour).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

from datafactory.errors import SceneError
from datafactory.types import F32, F64, I32, I64, U8

SCENE_FORMAT = 2
"""Version of the ``.npz`` layout. 1: geometry and the two-colour material table.
2: adds ``material_texture``, optional ``vertex_uv`` / ``vertex_color`` and the texture
pyramids (``tex_pixels``, ``tex_levels``). :meth:`SceneMesh.load` reads both."""


class Pattern(IntEnum):
    """Procedural texture patterns, evaluated from world-space hit points."""

    FLAT_NOISE = 0  # base colour with a faint value noise (imported colours)
    CHECKER = 1
    STRIPES = 2
    NOISE = 3
    BRICK = 4
    GRAIN = 5
    SURFACE = 6  # imported appearance: color_a x texel at the hit's UV x vertex colour
    PHOTO_BRICK = 7  # a photograph (skimage.data) mixing color_a and color_b, tri-planar
    PHOTO_GRASS = 8
    PHOTO_GRAVEL = 9


PHOTO_PATTERNS = (Pattern.PHOTO_BRICK, Pattern.PHOTO_GRASS, Pattern.PHOTO_GRAVEL)
"""Photographic patterns: sampled like image textures (filtered by the pixel footprint),
so the renderer, not :func:`~datafactory.scenes.materials.albedo`, evaluates them."""
PROCEDURAL_PATTERNS = tuple(p for p in Pattern if p != Pattern.SURFACE and p not in PHOTO_PATTERNS)
"""The patterns :func:`~datafactory.scenes.materials.albedo` evaluates from world points."""


@dataclass(frozen=True)
class Materials:
    """M materials; a texel mixes ``color_a`` and ``color_b`` by a pattern.

    color_a, color_b : (M, 3) uint8 sRGB
    pattern : (M,) int32, :class:`Pattern`
    scale_m : (M,) float32, pattern period in metres
    seed : (M,) int32, per-material noise seed
    texture : (M,) int32 index into :attr:`SceneMesh.textures`, -1 = none; None = all -1.
        Used by :attr:`Pattern.SURFACE` materials only.
    """

    color_a: U8
    color_b: U8
    pattern: I32
    scale_m: F32
    seed: I32
    texture: I32 | None = None

    def __len__(self) -> int:
        return int(self.pattern.shape[0])

    @property
    def texture_index(self) -> I32:
        """(M,) int32 texture of every material, -1 = none."""
        if self.texture is None:
            return np.full(len(self), -1, np.int32)
        return self.texture

    @classmethod
    def concat(cls, items: list[Materials], texture_offsets: list[int] | None = None) -> Materials:
        """One table of ``items`` in order; ``texture_offsets[i]`` is added to the texture
        indices of ``items[i]`` (the textures of a merged scene are concatenated)."""
        tex = None
        if any(m.texture is not None for m in items):
            offs = texture_offsets or [0] * len(items)
            tex = np.concatenate(
                [
                    np.where(m.texture_index >= 0, m.texture_index + o, -1)
                    for m, o in zip(items, offs, strict=True)
                ]
            ).astype(np.int32)
        return cls(
            np.concatenate([m.color_a for m in items]).astype(np.uint8),
            np.concatenate([m.color_b for m in items]).astype(np.uint8),
            np.concatenate([m.pattern for m in items]).astype(np.int32),
            np.concatenate([m.scale_m for m in items]).astype(np.float32),
            np.concatenate([m.seed for m in items]).astype(np.int32),
            tex,
        )


@dataclass(frozen=True)
class Texture:
    """One image texture as a mip pyramid.

    levels : (h_k, w_k, 3) uint8 sRGB, level 0 the image, each next level the 2x2 box
        average of the one before (:func:`datafactory.scenes.textures.mip_levels`), to 1x1.
    name : where it came from (file, or file and image index), for reports.
    """

    levels: tuple[U8, ...]
    name: str = "texture"

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of level 0, texels."""
        h, w = self.levels[0].shape[:2]
        return int(h), int(w)

    @property
    def nbytes(self) -> int:
        return int(sum(lv.nbytes for lv in self.levels))


@dataclass(frozen=True)
class SceneMesh:
    """A static scene.

    vertices : (V, 3) float64, metres, z up
    faces : (F, 3) int32, counter-clockwise seen from outside (normals point into free space)
    face_material : (F,) int32, index into ``materials``
    vertex_uv : (V, 2) float32 texture coordinates (u right, v up, repeating), or None
    vertex_color : (V, 3) uint8 sRGB vertex colours (255 where a part has none), or None
    textures : the images that ``materials.texture`` indexes
    info : JSON-able facts about where the scene came from (importer report), for reports
    """

    vertices: F64
    faces: I32
    face_material: I32
    materials: Materials
    name: str = "scene"
    kind: str = "procedural"
    vertex_uv: F32 | None = None
    vertex_color: U8 | None = None
    textures: tuple[Texture, ...] = ()
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise SceneError(f"scene {self.name!r}: faces must be (F, 3), got {self.faces.shape}")
        if len(self.faces) == 0:
            raise SceneError(f"scene {self.name!r} has no triangles")
        if self.face_material.shape != (len(self.faces),):
            raise SceneError(f"scene {self.name!r}: face_material must be (F,)")
        if self.face_material.max(initial=0) >= len(self.materials):
            raise SceneError(f"scene {self.name!r}: a face names a material that does not exist")
        nv = len(self.vertices)
        if self.vertex_uv is not None and self.vertex_uv.shape != (nv, 2):
            raise SceneError(f"scene {self.name!r}: vertex_uv must be (V, 2)")
        if self.vertex_color is not None and self.vertex_color.shape != (nv, 3):
            raise SceneError(f"scene {self.name!r}: vertex_color must be (V, 3)")
        if self.materials.texture_index.max(initial=-1) >= len(self.textures):
            raise SceneError(f"scene {self.name!r}: a material names a texture that does not exist")

    @property
    def bounds(self) -> F64:
        """(2, 3) min and max corners, metres."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def nbytes(self) -> int:
        """Bytes held by the scene's arrays (geometry, colours, UVs, texture pyramids)."""
        arrays: list[np.ndarray | None] = [
            self.vertices,
            self.faces,
            self.face_material,
            self.vertex_uv,
            self.vertex_color,
        ]
        held = sum(a.nbytes for a in arrays if a is not None)
        return int(held + sum(t.nbytes for t in self.textures))

    def textured_faces(self) -> np.ndarray:
        """(F,) bool: the faces that show an image texture."""
        m = self.materials
        tex = (m.pattern == int(Pattern.SURFACE)) & (m.texture_index >= 0)
        return tex[self.face_material]

    def save(self, path: Path) -> None:
        """Write ``path`` (.npz, exact arrays) atomically, plus a viewable ``.ply`` beside it.

        A scene without UVs, vertex colours or textures is written in format 1's layout
        (byte for byte as before format 2), so older readers keep reading it."""
        from datafactory.io.atomic import tmp_name

        path = Path(path)
        tmp = tmp_name(path)
        arrays: dict[str, np.ndarray] = {
            "vertices": self.vertices,
            "faces": self.faces,
            "face_material": self.face_material,
            "color_a": self.materials.color_a,
            "color_b": self.materials.color_b,
            "pattern": self.materials.pattern,
            "scale_m": self.materials.scale_m,
            "seed": self.materials.seed,
        }
        meta: dict = {"name": self.name, "kind": self.kind}
        if self._needs_format_2():
            meta.update(format=SCENE_FORMAT, info=self.info)
            meta["texture_names"] = [t.name for t in self.textures]
            arrays["material_texture"] = self.materials.texture_index
            if self.vertex_uv is not None:
                arrays["vertex_uv"] = self.vertex_uv
            if self.vertex_color is not None:
                arrays["vertex_color"] = self.vertex_color
            pixels, levels = pack_textures(self.textures)
            arrays["tex_pixels"], arrays["tex_levels"] = pixels, levels
        with open(tmp, "wb") as fh:
            arrays["meta"] = np.array(json.dumps(meta))
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
        tmp.replace(path)
        self.save_ply(path.with_suffix(".ply"))

    def _needs_format_2(self) -> bool:
        return bool(
            self.info
            or self.textures
            or self.vertex_uv is not None
            or self.vertex_color is not None
            or self.materials.texture is not None
        )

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
        """Read a scene ``.npz`` of format 1 or 2."""
        try:
            z = np.load(Path(path), allow_pickle=False)
            meta = json.loads(str(z["meta"]))
            fmt = int(meta.get("format", 1))
            if fmt > SCENE_FORMAT:
                raise SceneError(
                    f"scene file {path} has format {fmt}; this datafactory reads formats 1 to "
                    f"{SCENE_FORMAT}: upgrade datafactory, or rebuild the scenes"
                )
            tex = z["material_texture"] if "material_texture" in z.files else None
            mats = Materials(z["color_a"], z["color_b"], z["pattern"], z["scale_m"], z["seed"], tex)
            textures: tuple[Texture, ...] = ()
            if "tex_pixels" in z.files:
                textures = unpack_textures(
                    z["tex_pixels"], z["tex_levels"], meta.get("texture_names", [])
                )
            return cls(
                z["vertices"],
                z["faces"],
                z["face_material"],
                mats,
                meta["name"],
                meta["kind"],
                z["vertex_uv"] if "vertex_uv" in z.files else None,
                z["vertex_color"] if "vertex_color" in z.files else None,
                textures,
                meta.get("info", {}),
            )
        except (OSError, ValueError, KeyError) as exc:
            raise SceneError(f"cannot read scene file {path}: {exc}") from exc

    def face_colors(self) -> U8:
        """(F, 3) uint8 one representative sRGB colour per face: ``color_a``, times a
        texture's mean (its 1x1 level) and the mean of the face's vertex colours."""
        m = self.materials
        col = m.color_a[self.face_material].astype(np.float32)
        surf = m.pattern[self.face_material] == int(Pattern.SURFACE)
        if surf.any():
            if self.vertex_color is not None:
                vc = self.vertex_color[self.faces[surf]].astype(np.float32).mean(axis=1)
                col[surf] *= vc / 255.0
            if self.textures:
                means = np.array(
                    [t.levels[-1].reshape(3) for t in self.textures], np.float32
                ).reshape(-1, 3)
                tex = m.texture_index[self.face_material]
                has = surf & (tex >= 0)
                col[has] *= means[tex[has]] / 255.0
        return np.clip(np.rint(col), 0, 255).astype(np.uint8)

    def to_trimesh(self):  # trimesh is optional at type level
        import trimesh

        colors = np.concatenate(
            [self.face_colors(), np.full((len(self.faces), 1), 255, np.uint8)], axis=1
        )
        return trimesh.Trimesh(self.vertices, self.faces, face_colors=colors, process=False)

    @classmethod
    def merge(cls, parts: list[SceneMesh], name: str, kind: str) -> SceneMesh:
        verts, faces, fmat, mats, uvs, cols, tex_off = [], [], [], [], [], [], []
        textures: list[Texture] = []
        v_off = m_off = 0
        any_uv = any(p.vertex_uv is not None for p in parts)
        any_col = any(p.vertex_color is not None for p in parts)
        for p in parts:
            verts.append(p.vertices)
            faces.append(p.faces + v_off)
            fmat.append(p.face_material + m_off)
            mats.append(p.materials)
            n = len(p.vertices)
            uvs.append(p.vertex_uv if p.vertex_uv is not None else np.zeros((n, 2), np.float32))
            cols.append(
                p.vertex_color if p.vertex_color is not None else np.full((n, 3), 255, np.uint8)
            )
            tex_off.append(len(textures))
            textures += p.textures
            v_off += n
            m_off += len(p.materials)
        return cls(
            np.concatenate(verts).astype(np.float64),
            np.concatenate(faces).astype(np.int32),
            np.concatenate(fmat).astype(np.int32),
            Materials.concat(mats, tex_off),
            name,
            kind,
            np.concatenate(uvs).astype(np.float32) if any_uv else None,
            np.concatenate(cols).astype(np.uint8) if any_col else None,
            tuple(textures),
        )


def pack_textures(textures: tuple[Texture, ...]) -> tuple[U8, I64]:
    """Every level of every texture in one flat buffer.

    Returns
    -------
    pixels : (P,) uint8, the levels' texels row-major (3 bytes each), one after another
    levels : (L, 4) int64 rows (texture index, height, width, byte offset in ``pixels``)
    """
    rows, chunks, off = [], [], 0
    for i, t in enumerate(textures):
        for lv in t.levels:
            h, w = lv.shape[:2]
            rows.append((i, h, w, off))
            chunks.append(np.ascontiguousarray(lv, np.uint8).reshape(-1))
            off += h * w * 3
    table = np.array(rows, np.int64).reshape(-1, 4)
    base = _packed_base(chunks, off)
    if base is not None:  # the levels are views of one buffer, in order (a loaded scene)
        return base, table
    pixels = np.concatenate(chunks) if chunks else np.zeros(0, np.uint8)
    return pixels, table


def _packed_base(chunks: list[U8], total: int) -> U8 | None:
    """The one flat buffer ``chunks`` are consecutive views of, from its start, or None."""
    if not chunks:
        return None
    base = chunks[0].base
    while isinstance(base, np.ndarray) and isinstance(base.base, np.ndarray):
        base = base.base
    if not isinstance(base, np.ndarray) or base.ndim != 1 or base.dtype != np.uint8:
        return None
    if base.size != total or not base.flags.c_contiguous:
        return None
    start = base.__array_interface__["data"][0]
    off = 0
    for c in chunks:
        if c.__array_interface__["data"][0] != start + off:
            return None
        off += c.size
    return base


def unpack_textures(pixels: U8, levels: I64, names: list[str]) -> tuple[Texture, ...]:
    """The inverse of :func:`pack_textures`."""
    out: dict[int, list[U8]] = {}
    for i, h, w, off in np.asarray(levels, np.int64).reshape(-1, 4).tolist():
        out.setdefault(i, []).append(pixels[off : off + h * w * 3].reshape(h, w, 3))
    return tuple(
        Texture(tuple(out[i]), names[i] if i < len(names) else f"texture {i}") for i in sorted(out)
    )
