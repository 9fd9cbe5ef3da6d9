"""Imported files keep their appearance: a GLB with an embedded PNG (built with trimesh
here), an OBJ with MTL and PNG, a vertex-coloured PLY; glTF lands z-up; bad textures are a
warning (missing) or one line naming the file (corrupt); scene files round-trip."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from PIL import Image
from textured_scenes import (
    QUAD_FACES,
    bilinear_wrap,
    cool_texture,
    floor_hits,
    floor_shading,
    looking_down,
)

from datafactory.errors import SceneError
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.imported import load_mesh_file
from datafactory.scenes.mesh import Pattern, SceneMesh
from datafactory.scenes.textures import linear_to_srgb, remap_too_red, srgb_to_linear

S = 2.0  # quad side, metres
UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)


def _render_floor(scene: SceneMesh, intr):
    pose = looking_down(1.0, 1.0, 0.9)
    frame = RaycastRenderer(scene, texture_cone_rad=1.0 / intr.fx).render(intr, pose)
    inside, xy = floor_hits(intr, pose, S)
    return frame, inside, xy


def _baked(img: np.ndarray, factor_linear) -> np.ndarray:
    """The image times a linear factor, as sRGB uint8 -- the spec's formula, written out."""
    lin = srgb_to_linear(img / 255.0) * np.asarray(factor_linear)
    return np.rint(linear_to_srgb(lin) * 255.0).astype(np.uint8)


def test_a_glb_with_an_embedded_png_is_textured_per_pixel_and_lands_z_up(tmp_path, tiny_intr):
    img = cool_texture(16, 16, seed=1)
    # glTF is y-up: the floor is the xz-plane, facing +y; -z in glTF is +y in ours
    v = np.array([[0, 0, 0], [S, 0, 0], [S, 0, -S], [0, 0, -S]], np.float64)
    mat = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(img), baseColorFactor=[1.0, 0.6, 1.0, 1.0]
    )
    quad = trimesh.Trimesh(
        v, QUAD_FACES, visual=trimesh.visual.TextureVisuals(uv=UV, material=mat), process=False
    )
    path = tmp_path / "floor.glb"
    quad.export(path)
    scene = load_mesh_file(path)
    assert scene.info["up_axis"] == "y" and "glTF" in scene.info["up_axis_why"]
    np.testing.assert_allclose(scene.bounds, [[0, 0, 0], [S, S, 0]], atol=1e-12)
    assert scene.info["textured_faces"] == 1.0 and len(scene.textures) == 1
    frame, inside, xy = _render_floor(scene, tiny_intr)
    factor = np.array([1.0, np.rint(0.6 * 255) / 255.0, 1.0])  # trimesh keeps it as uint8
    texels = bilinear_wrap(_baked(img, factor), xy[..., 0] / S, xy[..., 1] / S)
    diff = np.abs(frame.rgb - texels * floor_shading() * 255.0)[inside]
    assert inside.mean() > 0.9 and diff.max() <= 1, diff.max()


def test_a_y_up_gltf_box_lands_z_up(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))  # x, y (up), z in glTF
    box.apply_translation((0.5, 1.0, -1.5))
    path = tmp_path / "box.glb"
    box.export(path)
    scene = load_mesh_file(path)
    np.testing.assert_allclose(scene.bounds, [[0, 0, 0], [1, 3, 2]], atol=1e-9)  # y-up -> z-up
    assert load_mesh_file(path, up_axis="z").bounds[1].tolist() == pytest.approx([1, 2, 0])


def test_scene_nodes_are_placed_in_world_coordinates(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    s = trimesh.Scene()
    s.add_geometry(
        box, node_name="a", transform=trimesh.transformations.translation_matrix((5, 0, 0))
    )
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])  # a mirroring node keeps outward normals
    s.add_geometry(box.copy(), node_name="b", transform=mirror)
    path = tmp_path / "two.glb"
    s.export(path)
    scene = load_mesh_file(path, up_axis="z")
    assert scene.info["geometries"] == 2 and len(scene.faces) == 24
    np.testing.assert_allclose(scene.bounds, [[-0.5, -0.5, -0.5], [5.5, 0.5, 0.5]], atol=1e-9)
    tri = scene.vertices[scene.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = np.where(tri.mean(1)[:, :1] > 2, [5.0, 0, 0], [0.0, 0, 0])
    assert np.all(np.einsum("ij,ij->i", n, tri.mean(1) - centre) > 0)  # every face faces out


def _write_obj(folder, tex_name: str | None, kd=(0.5, 0.5, 0.5)) -> object:
    lines = ["mtllib room.mtl", "usemtl floor"]
    lines += [f"v {x} {y} {z}" for x, y, z in [(0, 0, 0), (S, 0, 0), (S, S, 0), (0, S, 0)]]
    lines += [f"vt {u} {v}" for u, v in UV]
    lines += ["f 1/1 2/2 3/3", "f 1/1 3/3 4/4"]
    (folder / "room.obj").write_text("\n".join(lines) + "\n")
    mtl = ["newmtl floor", "Kd {} {} {}".format(*kd)]
    if tex_name:
        mtl.append(f"map_Kd {tex_name}")
    (folder / "room.mtl").write_text("\n".join(mtl) + "\n")
    return folder / "room.obj"


def test_an_obj_texture_is_multiplied_by_its_kd(tmp_path, tiny_intr):
    img = cool_texture(16, 16, seed=2)
    Image.fromarray(img).save(tmp_path / "floor.png")
    scene = load_mesh_file(_write_obj(tmp_path, "floor.png", kd=(0.5, 0.8, 1.0)))
    assert scene.info["up_axis"] == "z"
    frame, inside, xy = _render_floor(scene, tiny_intr)
    texels = bilinear_wrap(
        _baked(img, srgb_to_linear(np.array([0.5, 0.8, 1.0]))), xy[..., 0] / S, xy[..., 1] / S
    )
    assert np.abs(frame.rgb - texels * floor_shading() * 255.0)[inside].max() <= 1


def test_a_missing_texture_warns_naming_it_and_uses_the_material_colour(tmp_path, caplog):
    path = _write_obj(tmp_path, "gone.png", kd=(0.2, 0.4, 0.6))
    with caplog.at_level(logging.WARNING):
        scene = load_mesh_file(path)
    assert any("gone.png" in r.getMessage() and "floor" in r.getMessage() for r in caplog.records)
    assert scene.info["warnings"] and "gone.png" in scene.info["warnings"][0]
    assert not scene.textures and scene.materials.pattern.tolist() == [int(Pattern.FLAT_NOISE)]
    assert scene.materials.color_a[0].tolist() == [51, 102, 153]  # Kd, as written


def test_a_corrupt_texture_is_one_error_naming_the_file(tmp_path):
    png = tmp_path / "floor.png"
    Image.fromarray(cool_texture(16, 16)).save(png)
    png.write_bytes(png.read_bytes()[:60])  # truncated
    with pytest.raises(SceneError, match="floor.png") as err:
        load_mesh_file(_write_obj(tmp_path, "floor.png"))
    assert "\n" not in str(err.value)


def test_a_corrupt_embedded_image_is_one_error_naming_the_file(tmp_path):
    img = Image.fromarray(cool_texture(8, 8))
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img)
    quad = trimesh.Trimesh(
        np.array([[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]], float),
        QUAD_FACES,
        visual=trimesh.visual.TextureVisuals(uv=UV, material=mat),
        process=False,
    )
    blob = bytearray(quad.export(file_type="glb"))
    at = blob.find(b"IDAT")  # break the PNG's pixel data (its CRC no longer matches)
    blob[at + 8 : at + 16] = b"\x00" * 8
    path = tmp_path / "broken.glb"
    path.write_bytes(bytes(blob))
    with pytest.raises(SceneError, match="broken.glb: image 0"):
        load_mesh_file(path)


def test_vertex_colours_of_a_ply_are_interpolated_across_each_triangle(tmp_path, tiny_intr):
    v = np.array([[0, 0, 0], [S, 0, 0], [S, S, 0], [0, S, 0]], np.float64)
    cols = np.array([[20, 200, 60], [40, 60, 220], [230, 230, 40], [250, 5, 5]], np.uint8)
    trimesh.Trimesh(v, QUAD_FACES, vertex_colors=cols, process=False).export(tmp_path / "vc.ply")
    scene = load_mesh_file(tmp_path / "vc.ply")
    assert scene.info["remapped_vertex_colors"] == 1  # the red corner reads as paint
    kept = cols.astype(np.float64)
    kept[3] = remap_too_red(cols[3:], 65.0)[0][0]  # desaturated, not flat grey
    assert np.ptp(kept[3]) < np.ptp(cols[3].astype(float))
    frame, inside, xy = _render_floor(scene, tiny_intr)
    x, y = xy[..., 0] / S, xy[..., 1] / S
    # barycentrics in the two triangles (0, 1, 2) for x >= y and (0, 2, 3) above
    lower = x >= y
    w = np.where(
        lower[..., None],
        np.stack([1 - x, x - y, y], -1),
        np.stack([1 - y, x, y - x], -1),
    )
    c = np.where(lower[..., None, None], kept[[0, 1, 2]], kept[[0, 2, 3]])
    expected = np.einsum("hwk,hwkc->hwc", w, c) * floor_shading()
    edge = np.abs(x - y) < 0.02  # pixels on the diagonal may hit either triangle
    assert np.abs(frame.rgb - expected)[inside & ~edge].max() <= 1


def test_face_coloured_files_keep_the_first_release_materials(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    fc = np.tile(np.array([[30, 140, 200, 255], [220, 210, 30, 255]], np.uint8), (6, 1))
    box.visual.face_colors = fc
    box.export(tmp_path / "fc.ply")
    new = load_mesh_file(tmp_path / "fc.ply")
    old = load_mesh_file(tmp_path / "fc.ply", appearance="face")
    for f in ("vertices", "faces", "face_material"):
        np.testing.assert_array_equal(getattr(new, f), getattr(old, f))
    for f in ("color_a", "color_b", "pattern", "scale_m", "seed"):
        np.testing.assert_array_equal(getattr(new.materials, f), getattr(old.materials, f))
    assert new.vertex_color is None and not new.textures


def test_a_mesh_over_max_triangles_is_refused_before_it_is_processed(tmp_path):
    trimesh.creation.icosphere(subdivisions=3).export(tmp_path / "ball.ply")  # 1280 faces
    with pytest.raises(
        SceneError, match=r"1,280 triangles, more than \[scenes\] max_triangles = 1,000"
    ):
        load_mesh_file(tmp_path / "ball.ply", max_triangles=1000)


def test_a_textured_scene_file_round_trips_and_format_1_files_still_read(tmp_path):
    img = cool_texture(16, 16)
    Image.fromarray(img).save(tmp_path / "floor.png")
    scene = load_mesh_file(_write_obj(tmp_path, "floor.png"))
    scene.save(tmp_path / "s.npz")
    back = SceneMesh.load(tmp_path / "s.npz")
    for f in ("vertices", "faces", "face_material", "vertex_uv"):
        np.testing.assert_array_equal(getattr(back, f), getattr(scene, f))
    np.testing.assert_array_equal(back.materials.texture_index, scene.materials.texture_index)
    assert [t.shape for t in back.textures] == [(16, 16)] and back.info == scene.info
    for a, b in zip(back.textures[0].levels, scene.textures[0].levels, strict=True):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "s.ply").stat().st_size > 0
    # a file of the first format (no texture arrays) still loads
    m = scene.materials
    np.savez(
        tmp_path / "old.npz",
        vertices=scene.vertices,
        faces=scene.faces,
        face_material=scene.face_material,
        color_a=m.color_a,
        color_b=m.color_b,
        pattern=np.zeros(len(m), np.int32),
        scale_m=m.scale_m,
        seed=m.seed,
        meta=np.array('{"name": "old", "kind": "imported"}'),
    )
    old = SceneMesh.load(tmp_path / "old.npz")
    assert old.textures == () and old.vertex_uv is None and old.materials.texture is None
