"""`datafactory scenes MANIFEST --check`: what each scene is, as the importer assumed it,
and whether poses can be found in it; nothing written."""

from __future__ import annotations

import numpy as np
import trimesh
from textured_scenes import write_interior_glb
from typer.testing import CliRunner

from datafactory.cli import app


def test_scenes_check_reports_each_scene_and_fails_one_without_free_space(tmp_path):
    write_interior_glb(tmp_path / "room.glb")
    plane = trimesh.Trimesh(
        np.array([[0, 0, 0], [5, 0, 0], [5, 5, 0], [0, 5, 0]], float), [[0, 1, 2], [0, 2, 3]]
    )
    plane.export(tmp_path / "plane.ply")  # open: no position is enclosed
    m = tmp_path / "m.toml"
    m.write_text('[scenes]\nfiles = ["room.glb", "plane.ply"]\n')
    res = CliRunner().invoke(app, ["scenes", str(m), "--check"], env={"NO_COLOR": "1"})
    out = res.output
    assert res.exit_code == 1, out
    room, flat = out.split("scene 1:")
    assert "triangles 22" in room and "(4.00x3.00x2.50 m)" in room
    assert "up axis y (glTF is y-up by its specification" in room and "units: metres" in room
    assert "textured faces 100.0% (11 textures)" in room
    acc = float(room.split("pose acceptance ")[1].split("%")[0])
    assert 50 < acc < 100  # the box and the clearance take their share
    assert "up axis z" in flat and "pose acceptance 0.0%" in flat and "no free camera" in flat
    assert "2 scenes checked, 1 without free camera positions" in out
    assert not (tmp_path / "out").exists()
