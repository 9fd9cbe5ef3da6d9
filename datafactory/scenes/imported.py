"""Imported scenes: any mesh file trimesh loads, with the manifest's up axis and scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from datafactory.errors import SceneError
from datafactory.scenes.mesh import Materials, Pattern, SceneMesh


def _face_colors(mesh) -> np.ndarray:  # noqa: ANN001 - a trimesh.Trimesh
    visual = mesh.visual
    try:
        if visual.kind == "texture":
            visual = visual.to_color()
        fc = np.asarray(visual.face_colors)[:, :3]
    except Exception:  # no usable visual: trimesh's default grey
        fc = np.full((len(mesh.faces), 3), 160)
    return fc.astype(np.uint8)


def load_mesh_file(
    path: str | Path,
    up_axis: str = "z",
    scale: float = 1.0,
    red_threshold: float = 65.0,
    name: str | None = None,
) -> SceneMesh:
    """Load a mesh file as a z-up scene in metres.

    Colours within ``red_threshold`` (CIELAB ΔE, after shading) of the paint colour
    are replaced by a neutral grey, because red would read as "already seen".
    """
    import trimesh

    from datafactory.scenes.materials import min_delta_e_to_red

    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise SceneError(f"trimesh cannot load {path}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"{path} holds no triangles")
    v = np.asarray(loaded.vertices, dtype=np.float64) * float(scale)
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise SceneError(
            f"{path}: {bad.size} vertices are not finite numbers (vertex {int(bad[0])} is "
            f"{np.asarray(loaded.vertices)[bad[0]].tolist()})"
        )
    if up_axis == "y":  # y-up (glTF, many OBJ exports) -> z-up, right-handed
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    idx = np.asarray(loaded.faces, dtype=np.int64)
    if idx.min() < 0 or idx.max() >= len(v):
        raise SceneError(
            f"{path}: a face refers to vertex {int(idx.max() if idx.max() >= len(v) else idx.min())}, "
            f"but there are {len(v)} vertices"
        )
    faces = idx.astype(np.int32)
    fc = _face_colors(loaded)
    # One material per distinct colour (quantised to 4 bits a channel to bound the table).
    q = (fc >> 4).astype(np.int32)
    key = (q[:, 0] << 8) | (q[:, 1] << 4) | q[:, 2]
    uniq, face_material = np.unique(key, return_inverse=True)
    first = np.array([np.flatnonzero(face_material == i)[0] for i in range(len(uniq))])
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
    return SceneMesh(v, faces, face_material.astype(np.int32), mats, name or path.stem, "imported")
