"""Imported scenes: any mesh or scene file trimesh loads, as one z-up scene in metres.

What is kept of a file's appearance (``[scenes] appearance = "texture"``, the default):

- image textures: glTF ``baseColorTexture`` times ``baseColorFactor``, OBJ ``map_Kd``
  times ``Kd``, sampled per pixel at the hit's interpolated UV
  (:mod:`datafactory.scenes.textures`);
- vertex colours (PLY, glTF ``COLOR_0``), interpolated across each triangle;
- face colours and untextured material colours, one material per distinct colour (4 bits a
  channel) with a faint noise, as every importer before this one did.

A scene file with many geometries and nodes (glTF, multi-material OBJ) becomes one mesh in
world coordinates: every node's transform is applied (a mirroring transform flips its
triangles' winding). glTF is y-up by its specification, so ``up_axis = "auto"`` (the
default) reads ``.glb``/``.gltf`` as y-up and everything else as z-up; ``up_axis`` and
``scale`` override. ``appearance = "face"`` is the importer of the first release: one colour
per face (textures averaged by trimesh's ``to_color``).

Colours that would read as paint (within the ΔE threshold of red under some shading) are
changed: a face or material colour becomes grey (as in the first release), a vertex colour
or a texel is desaturated towards its own grey until it is far enough from red
(:func:`~datafactory.scenes.textures.remap_too_red`), so textures keep their structure.

Bad input is one :class:`~datafactory.errors.SceneError` naming the file; a missing texture
image is a warning naming it (the material's colour is used instead).
"""

from __future__ import annotations

import base64
import json
import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datafactory.errors import SceneError
from datafactory.scenes.mesh import Materials, Pattern, SceneMesh, Texture

log = logging.getLogger(__name__)

GLTF_SUFFIXES = (".glb", ".gltf")
DEFAULT_GREY = 160
"""Faces of a file without any usable colour (the first release's fallback)."""
MAX_TRIANGLES = 5_000_000
"""Default ``[scenes] max_triangles``."""
MIB_PER_MILLION_TRIANGLES = 240
"""A worker's peak memory per million scene triangles, while it builds the BVH (it holds
about half that afterwards: the scene's arrays and the BVH), measured on 2M and 5M
triangles (BENCHMARKS.md, "Big meshes")."""


# -- the first release's importer (appearance = "face") ----------------------------
def _face_colors(mesh) -> np.ndarray:  # a trimesh.Trimesh
    visual = mesh.visual
    try:
        if visual.kind == "texture":
            visual = visual.to_color()
        fc = np.asarray(visual.face_colors)[:, :3]
    except Exception:  # no usable visual: trimesh's default grey
        fc = np.full((len(mesh.faces), 3), DEFAULT_GREY)
    return fc.astype(np.uint8)


def _color_materials(fc: np.ndarray, red_threshold: float) -> tuple[Materials, np.ndarray, int]:
    """One FLAT_NOISE material per distinct colour (quantised to 4 bits a channel to bound
    the table); the first face of each class gives its colour. Returns the materials,
    (F,) int32 face material and how many materials were remapped away from red."""
    from datafactory.scenes.materials import min_delta_e_to_red

    q = (fc >> 4).astype(np.int32)
    key = (q[:, 0] << 8) | (q[:, 1] << 4) | q[:, 2]
    uniq, first, face_material = np.unique(key, return_index=True, return_inverse=True)
    color_a = fc[first].copy()
    too_red = min_delta_e_to_red(color_a) <= red_threshold + 5.0
    color_a[too_red] = (150, 150, 150)
    color_b = (color_a.astype(np.float32) * 0.8).astype(np.uint8)
    m = len(uniq)
    mats = Materials(
        color_a,
        color_b,
        np.full(m, int(Pattern.FLAT_NOISE), np.int32),
        np.full(m, 0.5, np.float32),
        np.arange(m, dtype=np.int32),
    )
    return mats, face_material.reshape(-1).astype(np.int32), int(too_red.sum())


def _checked_vertices(path: Path, raw: np.ndarray, scale: float, up_axis: str) -> np.ndarray:
    v = np.asarray(raw, dtype=np.float64) * float(scale)
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise SceneError(
            f"{path}: {bad.size} vertices are not finite numbers (vertex {int(bad[0])} is "
            f"{np.asarray(raw)[bad[0]].tolist()})"
        )
    if up_axis == "y":  # y-up (glTF, many OBJ exports) -> z-up, right-handed
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    return v


def _checked_faces(path: Path, idx: np.ndarray, n_vertices: int) -> np.ndarray:
    idx = np.asarray(idx, dtype=np.int64)
    if idx.min() < 0 or idx.max() >= n_vertices:
        raise SceneError(
            f"{path}: a face refers to vertex {int(idx.max() if idx.max() >= n_vertices else idx.min())}, "
            f"but there are {n_vertices} vertices"
        )
    return idx.astype(np.int32)


def _check_size(path: Path, n_faces: int, max_triangles: int) -> None:
    if n_faces > max_triangles:
        raise SceneError(
            f"{path}: {n_faces:,} triangles, more than [scenes] max_triangles = {max_triangles:,}; "
            f"raise it if the workers have the memory (a worker needs about "
            f"{MIB_PER_MILLION_TRIANGLES} MiB per million triangles) or decimate the mesh"
        )


def _load_face_colours(
    path: Path, up_axis: str, scale: float, red_threshold: float, name: str, max_triangles: int
) -> SceneMesh:
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise SceneError(f"trimesh cannot load {path}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"{path} holds no triangles")
    _check_size(path, len(loaded.faces), max_triangles)
    v = _checked_vertices(path, loaded.vertices, scale, up_axis)
    faces = _checked_faces(path, loaded.faces, len(v))
    mats, face_material, _ = _color_materials(_face_colors(loaded), red_threshold)
    return SceneMesh(v, faces, face_material, mats, name, "imported")


# -- references a file makes to images: checked before trimesh reads it --------------
@dataclass
class _Refs:
    """What a pre-scan of a file's texture references found."""

    warnings: list[str] = field(default_factory=list)
    kd: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """OBJ: material name -> Kd as written (sRGB in [0, 1])."""


def _verify_image(data: bytes, what: str) -> None:
    """A one-line SceneError naming ``what`` when ``data`` is not an image PIL can read."""
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as img:
            img.verify()
    except Exception as exc:  # noqa: BLE001 - PIL raises many kinds
        raise SceneError(f"{what}: not a readable image ({type(exc).__name__}: {exc})") from None


def _obj_refs(path: Path) -> _Refs:
    refs = _Refs()
    libs: list[str] = []
    with open(path, "rb") as fh:
        for raw in fh:
            if raw[:6].lower() == b"mtllib":
                libs += raw[6:].decode("utf-8", "replace").split()
    for lib in libs:
        mtl = path.parent / lib
        if not mtl.is_file():
            refs.warnings.append(
                f"{path}: material library {lib} not found (looked for {mtl}); "
                "its materials get trimesh's default colour"
            )
            continue
        material = ""
        for line in mtl.read_text("utf-8", "replace").splitlines():
            parts = line.strip().split()
            if len(parts) < 2:
                continue
            key = parts[0].lower()
            if key == "newmtl":
                material = " ".join(parts[1:])
            elif key == "kd" and len(parts) >= 4:
                try:
                    refs.kd[material] = (float(parts[1]), float(parts[2]), float(parts[3]))
                except ValueError:
                    pass
            elif key == "map_kd":
                tex = line.strip()[6:].strip()
                img = path.parent / tex  # where trimesh looks: beside the OBJ
                where = f"map_Kd of material {material!r} in {lib}"
                if not img.is_file():
                    refs.warnings.append(
                        f"{path}: texture {tex} ({where}) not found (looked for {img}); "
                        f"material {material!r} uses its colour Kd"
                    )
                else:
                    _verify_image(img.read_bytes(), f"{img} ({where})")
    return refs


def _gltf_header(path: Path) -> tuple[dict, bytes | None] | None:
    """The glTF JSON and the GLB binary chunk, or None when the file is not readable glTF
    (trimesh then says what is wrong)."""
    try:
        data = path.read_bytes()
        if path.suffix.lower() == ".glb":
            magic, _version, _length = struct.unpack_from("<4sII", data, 0)
            if magic != b"glTF":
                return None
            n0, t0 = struct.unpack_from("<I4s", data, 12)
            if t0 != b"JSON":
                return None
            header = json.loads(data[20 : 20 + n0])
            rest = 20 + n0
            binary = None
            if len(data) >= rest + 8:
                n1, t1 = struct.unpack_from("<I4s", data, rest)
                if t1 == b"BIN\x00":
                    binary = data[rest + 8 : rest + 8 + n1]
            return header, binary
        return json.loads(data), None
    except Exception:  # noqa: BLE001 - any structural problem: trimesh reports it
        return None


def _gltf_refs(path: Path) -> _Refs:
    refs = _Refs()
    parsed = _gltf_header(path)
    if parsed is None:
        return refs
    header, binary = parsed
    buffers = header.get("buffers", [])
    views = header.get("bufferViews", [])
    for i, img in enumerate(header.get("images", [])):
        label = img.get("name") or img.get("uri", "")[:40] or img.get("mimeType", "")
        what = f"{path}: image {i} ({label})"
        try:
            if "uri" in img:
                uri = str(img["uri"])
                if uri.startswith("data:"):
                    data = base64.b64decode(uri.split(",", 1)[1])
                else:
                    from urllib.parse import unquote

                    f = path.parent / unquote(uri)
                    if not f.is_file():
                        refs.warnings.append(
                            f"{path}: texture {uri} (image {i}) not found (looked for {f}); "
                            "its materials use their baseColorFactor"
                        )
                        continue
                    data, what = f.read_bytes(), f"{f} (image {i} of {path.name})"
            elif "bufferView" in img:
                view = views[int(img["bufferView"])]
                buf = buffers[int(view.get("buffer", 0))]
                if "uri" in buf:
                    blob = (path.parent / str(buf["uri"])).read_bytes()
                else:
                    blob = binary or b""
                start = int(view.get("byteOffset", 0))
                data = blob[start : start + int(view["byteLength"])]
            else:
                continue
        except (OSError, KeyError, IndexError, ValueError, TypeError):
            continue  # a structural problem: trimesh's load reports it
        if img.get("mimeType", "") == "image/ktx2":
            refs.warnings.append(f"{what}: KTX2 textures are not supported; colour used")
            continue
        _verify_image(data, what)
    return refs


# -- the importer -----------------------------------------------------------------
def resolve_up_axis(path: Path, up_axis: str) -> tuple[str, str]:
    """(axis, why): ``"auto"`` is y for glTF (its specification) and z otherwise."""
    if up_axis != "auto":
        return up_axis, "set by [scenes] up_axis"
    if path.suffix.lower() in GLTF_SUFFIXES:
        return "y", "glTF is y-up by its specification ([scenes] up_axis = 'z' overrides)"
    return "z", "assumed for non-glTF files ([scenes] up_axis = 'y' for y-up exports)"


def _instances(loaded) -> list[tuple[str, Any, np.ndarray]]:
    """(node name, trimesh.Trimesh, (4, 4) world transform) of every triangle geometry,
    sorted by node name (a scene graph's order is not guaranteed)."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [("mesh", loaded, np.eye(4))]
    if not isinstance(loaded, trimesh.Scene):
        return []
    out = []
    for node in sorted(loaded.graph.nodes_geometry, key=str):
        T, gname = loaded.graph[node]
        geom = loaded.geometry.get(gname)
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            out.append((str(node), geom, np.asarray(T, np.float64)))
    return out


def _image_array(img, what: str) -> np.ndarray:  # a PIL image
    try:
        return np.asarray(img.convert("RGB"), np.uint8)
    except Exception as exc:  # noqa: BLE001 - PIL raises many kinds
        raise SceneError(f"{what}: cannot decode the texture image ({exc})") from None


def _srgb_u8(linear: np.ndarray) -> np.ndarray:
    from datafactory.scenes.textures import linear_to_srgb

    return np.rint(linear_to_srgb(np.asarray(linear, np.float64)) * 255.0).astype(np.uint8)


@dataclass
class _Part:
    """One geometry instance, in world coordinates, and its appearance."""

    vertices: np.ndarray  # (V, 3) float64, file units, file axes
    faces: np.ndarray  # (F, 3) int64
    face_color: np.ndarray | None = None  # (F, 3) uint8: a FLAT_NOISE colour per face
    uv: np.ndarray | None = None  # (V, 2)
    vertex_color: np.ndarray | None = None  # (V, 3) uint8
    image: object = None  # a PIL image (decoded later, once per distinct image)
    image_name: str = ""
    factor_linear: tuple[float, float, float] = (1.0, 1.0, 1.0)


def _part(path: Path, node: str, mesh, T: np.ndarray, refs: _Refs) -> _Part:
    import trimesh

    v = np.asarray(mesh.vertices, np.float64)
    if not np.allclose(T, np.eye(4)):
        v = v @ T[:3, :3].T + T[:3, 3]
    f = np.asarray(mesh.faces, np.int64)
    if np.linalg.det(T[:3, :3]) < 0:  # a mirroring node: keep the normals pointing out
        f = f[:, ::-1]
    part = _Part(v, f)
    visual = mesh.visual
    n = len(v)
    if isinstance(visual, trimesh.visual.TextureVisuals):
        mat = visual.material
        tm = trimesh.visual.material
        pbr = isinstance(mat, tm.PBRMaterial)
        image = None
        if pbr:
            image = mat.baseColorTexture
        elif isinstance(mat, tm.SimpleMaterial):
            image = mat.image
        mname = str(mat.name or node) if isinstance(mat, tm.Material) else node
        if pbr:
            bcf = mat.baseColorFactor
            factor = np.asarray(bcf, np.float64)[:3] / 255.0 if bcf is not None else np.ones(3)
        elif mname in refs.kd:
            from datafactory.scenes.textures import srgb_to_linear

            factor = srgb_to_linear(np.clip(refs.kd[mname], 0.0, 1.0))
        elif image is not None:
            factor = np.ones(3)
        else:
            factor = None
        vc = (visual.vertex_attributes or {}).get("color")
        if vc is not None and len(vc) == n:
            part.vertex_color = np.asarray(vc, np.uint8)[:, :3]
        uv = visual.uv
        if image is not None and uv is not None and len(uv) == n:
            part.uv = np.asarray(uv, np.float64)
            part.image = image
            part.image_name = f"{path.name}: {image.info.get('file_path') or mname}"
            f3 = np.asarray(factor if factor is not None else np.ones(3), np.float64)
            part.factor_linear = (float(f3[0]), float(f3[1]), float(f3[2]))
        elif part.vertex_color is None:
            if factor is None:  # OBJ material without Kd: trimesh's main colour
                main = mat.main_color if isinstance(mat, tm.Material) else None
                col = np.asarray(main if main is not None else [DEFAULT_GREY] * 3, np.uint8)[:3]
            else:
                col = _srgb_u8(factor) if pbr else np.rint(np.clip(refs.kd[mname], 0, 1) * 255)
            part.face_color = np.broadcast_to(np.asarray(col, np.uint8), (len(f), 3)).copy()
    elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        part.vertex_color = np.asarray(visual.vertex_colors, np.uint8)[:, :3]
    else:
        part.face_color = _face_colors(mesh)
    return part


def load_mesh_file(
    path: str | Path,
    up_axis: str = "auto",
    scale: float = 1.0,
    red_threshold: float = 65.0,
    name: str | None = None,
    appearance: str = "texture",
    max_triangles: int = MAX_TRIANGLES,
) -> SceneMesh:
    """Load a mesh or scene file as a z-up scene in metres (see the module doc).

    Parameters
    ----------
    up_axis : ``"auto"`` (y for glTF, z otherwise), ``"z"`` or ``"y"``
    scale : metres per file unit
    red_threshold : the paint ΔE threshold; colours within it (+5) of red become grey
    appearance : ``"texture"`` (textures, vertex colours) or ``"face"`` (the first release's
        one colour per face)
    max_triangles : a file with more triangles is refused (one line) before it is processed
    """
    import trimesh

    from datafactory.scenes.textures import prepare_texture, remap_too_red

    path = Path(path)
    name = name or path.stem
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    axis, why = resolve_up_axis(path, up_axis)
    if appearance == "face":
        return _load_face_colours(path, axis, scale, red_threshold, name, max_triangles)

    suffix = path.suffix.lower()
    refs = (
        _obj_refs(path)
        if suffix == ".obj"
        else (_gltf_refs(path) if suffix in GLTF_SUFFIXES else _Refs())
    )
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:
        raise SceneError(f"trimesh cannot load {path}: {exc}") from exc
    inst = _instances(loaded)
    n_faces = int(sum(len(m.faces) for _, m, _ in inst))
    if n_faces == 0:
        raise SceneError(f"{path} holds no triangles")
    _check_size(path, n_faces, max_triangles)
    for w in refs.warnings:
        log.warning("warning: %s", w)
    parts = [_part(path, node, m, T, refs) for node, m, T in inst]

    v = _checked_vertices(path, np.concatenate([p.vertices for p in parts]), scale, axis)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts])
    faces = _checked_faces(
        path, np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=False)]), len(v)
    )
    n_of = [len(p.faces) for p in parts]
    face_part = np.repeat(np.arange(len(parts)), n_of)

    # Face-coloured parts first: with no textured or vertex-coloured part this is exactly
    # the first release's material table (so such files give the same scenes).
    flat = np.array([p.face_color is not None for p in parts])
    face_material = np.zeros(len(faces), np.int32)
    tables: list[Materials] = []
    remapped_materials = 0
    flat_faces = flat[face_part]
    if flat.any():
        fc = np.concatenate([p.face_color for p in parts if p.face_color is not None])
        mats, fm, remapped_materials = _color_materials(fc, red_threshold)
        face_material[flat_faces] = fm
        tables.append(mats)

    textures: list[Texture] = []
    tex_key: dict[tuple, int] = {}
    remapped_texels = 0
    surf_tex: list[int] = []
    base = len(tables[0]) if tables else 0
    for k, p in enumerate(parts):
        if p.face_color is not None:
            continue
        t = -1
        if p.image is not None:
            key = (id(p.image), p.factor_linear)
            if key not in tex_key:
                arr = _image_array(p.image, p.image_name)
                tex, n_red = prepare_texture(
                    arr, np.array(p.factor_linear), red_threshold, p.image_name
                )
                tex_key[key] = len(textures)
                textures.append(tex)
                remapped_texels += n_red
            t = tex_key[key]
        face_material[face_part == k] = base + len(surf_tex)
        surf_tex.append(t)
    if surf_tex:
        m = len(surf_tex)
        white = np.full((m, 3), 255, np.uint8)
        tables.append(
            Materials(
                white,
                white.copy(),
                np.full(m, int(Pattern.SURFACE), np.int32),
                np.full(m, 1.0, np.float32),
                np.arange(m, dtype=np.int32),
                np.array(surf_tex, np.int32),
            )
        )
    materials = Materials.concat(tables) if len(tables) > 1 else tables[0]

    uv = None
    if any(p.uv is not None for p in parts):
        uv = np.concatenate(
            [p.uv if p.uv is not None else np.zeros((len(p.vertices), 2)) for p in parts]
        ).astype(np.float32)
    vcol = None
    remapped_vertices = 0
    if any(p.vertex_color is not None for p in parts):
        vcol = np.concatenate(
            [
                p.vertex_color
                if p.vertex_color is not None
                else np.full((len(p.vertices), 3), 255, np.uint8)
                for p in parts
            ]
        ).astype(np.uint8)
        vcol, bad = remap_too_red(vcol, red_threshold)
        remapped_vertices = int(bad.sum())

    surf = materials.pattern[face_material] == int(Pattern.SURFACE)
    textured = surf & (materials.texture_index[face_material] >= 0)
    info = {
        "source": str(path),
        "up_axis": axis,
        "up_axis_why": why,
        "scale": float(scale),
        "units": "metres" if scale == 1.0 else f"{scale:g} m per file unit",
        "geometries": len(parts),
        "triangles": int(len(faces)),
        "textured_faces": float(textured.mean()),
        "vertex_colored_faces": float((surf & ~textured).mean()) if vcol is not None else 0.0,
        "textures": [{"name": t.name, "size": list(t.shape)} for t in textures],
        "remapped_texels": remapped_texels,
        "remapped_vertex_colors": remapped_vertices,
        "remapped_materials": remapped_materials,
        "warnings": refs.warnings,
    }
    return SceneMesh(
        v, faces, face_material, materials, name, "imported", uv, vcol, tuple(textures), info
    )
