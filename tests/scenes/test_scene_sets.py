"""Scene sets: globs and directories in [scenes] files, deterministic scene draws, what the
new [scenes] settings do to the manifest hash, and the renderer cache bounded by memory."""

from __future__ import annotations

from pathlib import Path

import pytest

from datafactory.errors import ManifestError
from datafactory.manifest import load_manifest, parse_manifest
from datafactory.pipeline import scene_for_shard


def _mesh(path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")


def test_globs_and_directories_expand_to_sorted_files(tmp_path):
    for rel in ("scans/b/mesh.ply", "scans/a/mesh.ply", "lib/x.obj", "lib/sub/y.glb"):
        _mesh(tmp_path / rel)
    (tmp_path / "lib" / "notes.txt").write_text("not a mesh")
    m = tmp_path / "m.toml"
    m.write_text('[scenes]\nfiles = ["scans/*/mesh.ply", "lib", "lib/x.obj"]\n')
    files = load_manifest(m).scenes.files
    rel = [str(Path(f).relative_to(tmp_path.resolve())) for f in files]
    assert rel == [
        "scans/a/mesh.ply",
        "scans/b/mesh.ply",
        "lib/sub/y.glb",
        "lib/x.obj",
        "lib/x.obj",
    ]


@pytest.mark.parametrize(
    "entry,what", [("nope/*.ply", "matches no file"), ("empty", "holds no mesh")]
)
def test_a_glob_or_directory_without_meshes_is_one_line(tmp_path, entry, what):
    (tmp_path / "empty").mkdir()
    m = tmp_path / "m.toml"
    m.write_text(f'[scenes]\nfiles = ["{entry}"]\n')
    with pytest.raises(ManifestError, match=what) as err:
        load_manifest(m)
    assert "[scenes].files[0]" in str(err.value) and "\n" not in str(err.value)


def test_random_draws_are_deterministic_and_cover_the_set():
    man = parse_manifest({"run": {"seed": 4}, "scenes": {"draw": "random"}})
    a = [scene_for_shard(man, i, 5) for i in range(200)]
    assert a == [scene_for_shard(man, i, 5) for i in range(200)]
    assert set(a) == set(range(5)) and a != [i % 5 for i in range(200)]
    other = parse_manifest({"run": {"seed": 5}, "scenes": {"draw": "random"}})
    assert a != [scene_for_shard(other, i, 5) for i in range(200)]
    assert [scene_for_shard(parse_manifest({}), i, 3) for i in range(6)] == [0, 1, 2, 0, 1, 2]


def test_new_scene_settings_and_the_manifest_hash():
    base = parse_manifest({}).hash()
    # procedural scenes: the importer's settings make no data, so the hash is the first release's
    for scenes in ({"up_axis": "z"}, {"appearance": "face"}, {"appearance": "texture"}):
        assert parse_manifest({"scenes": scenes}).hash() == base
    assert parse_manifest({"scenes": {"up_axis": "y"}}).hash() != base
    for scenes in ({"draw": "random"}, {"max_triangles": 10}):  # omitted only at the default
        assert parse_manifest({"scenes": scenes}).hash() != base
    # imported scenes: the new importer's data never resumes an OUT of the old one
    files = {"files": ["/data/a.ply"]}
    new = parse_manifest({"scenes": files}).hash()
    old = parse_manifest({"scenes": {**files, "appearance": "face", "up_axis": "z"}}).hash()
    assert new != old
    assert parse_manifest({"scenes": {**files, "appearance": "face"}}).hash() not in (new, old)


class _Fake:
    def __init__(self, nbytes: int) -> None:
        self.nbytes = nbytes


def test_the_renderer_cache_is_bounded_by_memory(monkeypatch):
    from datafactory import pipeline

    monkeypatch.setattr(pipeline, "_SCENE_CACHE", pipeline.OrderedDict())
    cache = pipeline._SCENE_CACHE
    for k, size in enumerate((400, 300, 200)):
        cache[k] = _Fake(size)
    pipeline._evict(keep_bytes=600)
    assert list(cache) == [1, 2]  # the least recently used went first
    cache[3] = _Fake(5000)  # bigger than the budget on its own: kept, alone
    pipeline._evict(keep_bytes=600, keep_last=True)
    assert list(cache) == [3]
