"""Every checked-in manifest and every golden manifest keeps its hash.

The hashes below were computed with the code that special-cased the first release's
settings inside ``Manifest.hash``, before those cases became the manifest's version and its
one migration (:mod:`datafactory.config.migration`); an OUT made from any of these
manifests by an earlier version resumes only while they hold (docs/upgrading.md).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from datafactory.experiments.plan import derived_manifest
from datafactory.experiments.recipe import load_recipe
from datafactory.manifest import load_manifest, parse_manifest

ROOT = Path(__file__).resolve().parents[1]

CHECKED_IN: dict[str, str] = {
    "manifests/dagger-data.toml": "eaa9671dc2e40a92f7bccc4a1dee7605315d16952a74e64c864b85460a7d0b1d",
    "manifests/dagger-depth.toml": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "manifests/dagger-fly.toml": "d1670682acadbcf142c705620e8da2c0a3481ba5b38398515c30c07ebd6577a0",
    "manifests/dagger-pixel.toml": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "manifests/flights-paper.toml": "aadc07d5ac915e943cf17f12bb78fd59f0a1be4d6b3dae8a8a20696f0ef888d5",
    "manifests/flights-smoke.toml": "0e746096f76c4178b4862527f1661bc3b2470866db04c7dcdca54cee8d004b1b",
    "manifests/imported.toml": "a35c398ab56fa1837d8e6fe88be92d1364f68f2cd0d39c6b1cff7f46d4fcc033",
    "manifests/paper-2d.toml": "4a7c4b9bcb587760c4c3b77019401a37720f65eab72912298657ee2506ca4b48",
    "manifests/paper-3d.toml": "834ec3fb70fa28d5b9a9e37bcc4698470fa89f5242462f3d883eed805a49d9f0",
    "manifests/smoke.toml": "a62b1b4f6ddac2d4925a64407c52284c94725fb97796e158770ea25da2fca835",
    "manifests/train-explorer-20k-pixel.toml": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "manifests/train-explorer-20k.toml": "dcd31b3557a7db79be9472b69afc4724ce6e8178e6dc07b03aba0f6abf2da7de",
    "manifests/train-explorer-lite0-pixel-depth-only.toml": "dcd31b3557a7db79be9472b69afc4724ce6e8178e6dc07b03aba0f6abf2da7de",
    "manifests/train-explorer-lite0-pixel.toml": "dcd31b3557a7db79be9472b69afc4724ce6e8178e6dc07b03aba0f6abf2da7de",
    "manifests/train-explorer-lite0.toml": "dcd31b3557a7db79be9472b69afc4724ce6e8178e6dc07b03aba0f6abf2da7de",
    "manifests/train-explorer-e2e.toml": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "manifests/train-explorer.toml": "460a10420276c80d8fad37ac528fc7c19f31e286ac6c47ec91bcf7985cfa4038",
    "manifests/train-lite.toml": "dc90f2701783e6fcff0fd0ed8e689f9eaa4d8ec9f6236d345ac1b5763c40c504",
    "manifests/train-paper.toml": "ece08d168b73ac9dec688dc2665b7e0d3436f06327dd55520b61637e0000c970",
    "examples/flights-smoke-pybullet.toml": "5a63a96e4d2413fcaf01a816365f864addc9eb3e5bcb7ac91a8b6b36c167d1a7",
    "scenes/recipes/default.toml": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
}
"""Manifest files of the repository -> the hash of their table as written (file paths as
written, so the hash does not depend on where the checkout is)."""

RECIPE_DERIVED: dict[str, str] = {
    "recipes/drone-model:4711-kinematic": "e9877d1a0347cb8a58c76ac8d59b2574be8f5912a5d6e66c05a3aea7c8639db0",
    "recipes/drone-model:4711-pybullet": "a3f7d6d668edb6a54bf0f0fb4a33a407f3688f5847219fabca88088329e14878",
    "recipes/drone-model:5813-kinematic": "99a45c1372d24980adca6c82d8377658375a4239ae81e3f22f807965c768af97",
    "recipes/drone-model:5813-pybullet": "83cf530ed940bea8dc979c89e3f4de832e993c9ad993c2b656657a2d963e9cb1",
    "recipes/drone-model:6917-kinematic": "730bdfc70460525f7e01bc5626d4be3a3c874e5f2b08edc6ff7791d5bb6b78ec",
    "recipes/drone-model:6917-pybullet": "e55a6b3681ff6e13b0517693b3286f96ac419bbac50bc203e4f83f894b7df900",
    "recipes/flights-dynamics:4711-kinematic": "e9877d1a0347cb8a58c76ac8d59b2574be8f5912a5d6e66c05a3aea7c8639db0",
    "recipes/flights-dynamics:4711-pybullet": "a3f7d6d668edb6a54bf0f0fb4a33a407f3688f5847219fabca88088329e14878",
    "recipes/flights-dynamics:5813-kinematic": "99a45c1372d24980adca6c82d8377658375a4239ae81e3f22f807965c768af97",
    "recipes/flights-dynamics:5813-pybullet": "83cf530ed940bea8dc979c89e3f4de832e993c9ad993c2b656657a2d963e9cb1",
    "recipes/flights-dynamics:6917-kinematic": "730bdfc70460525f7e01bc5626d4be3a3c874e5f2b08edc6ff7791d5bb6b78ec",
    "recipes/flights-dynamics:6917-pybullet": "e55a6b3681ff6e13b0517693b3286f96ac419bbac50bc203e4f83f894b7df900",
    "recipes/flights-teacher:2718-kinematic": "be881ba0149859235c4c6967ff20291df405c013fee1782dab5f0b4b83e3de13",
    "recipes/flights-teacher:6151-kinematic": "4d667d7197fe22114bb2b8e2dd54531f719d93895a9b12ff23d934a227edcc20",
    "recipes/flights-teacher:8123-kinematic": "2e194ebd41ac4f0aea200cccf152d0b2221f2a7e499bf628d83fc673f9031434",
    "recipes/flights-teacher:9091-kinematic": "8bb49b42ae6ba532fe211124b68ff8d6d564d145936634122346c72f74fa3fe0",
    "recipes/flights-teacher:1234-kinematic": "51308cb24d38298814ad65ab6161363d55ddf0c72160a2258073cc8afb217984",
    "recipes/flights-teacher:4242-kinematic": "b81f8b54dec4e16c81fa01aab64bb432bbfe0f00928cc9a21896c602ca6fda47",
    "recipes/flights-teacher:31337-kinematic": "8f8d5f22461a74a4068bfd042ae029ef3324868131d436387c56cc026e2c4e77",
    "recipes/flights-teacher:5150-kinematic": "405f3389ccc5d0cfcc423bd296c2730f67ca8249f5eba575ab6058277248fef9",
    "recipes/flights-teacher:7777-kinematic": "bbcd0d1db7a067296112dbd651e9bd5799a569c55d8f90ad8d27fd665844936a",
    "recipes/flights-teacher:1111-kinematic": "dd83154988fb943e1538d4a6b755afc13e50a88295a18481612eef51bd2dca11",
    "recipes/flights-teacher:2222-kinematic": "38224dd0d81558764d291be15572f912461594dbaaa3e41a811c956852e15e94",
    "recipes/flights-teacher:3333-kinematic": "aa350c9ab9d92e60c2ee1d9c2ec280c5eedee766ede3d4a860edf7d687957a42",
    "recipes/flights-teacher:6062-kinematic": "c1471dffc4d6734883a962bde0f8f64559dd1612638a5c0f03ab8c8e522e1ab7",
    "recipes/flights-teacher:7172-kinematic": "e136865a50e80c2ae221b4f489ce69bc3168323048bb834fa74eaeccf20a3779",
    "recipes/flights-teacher:8283-kinematic": "70fd380be570dea4c4d4324313e97c0b266af4455f93f225b555b45460d081f0",
}
"""``recipes/NAME:SEED-DYNAMICS`` -> the hash of the manifest a flights recipe derives."""

_FILES: dict = {"files": ["a.ply"]}
VARIANTS: dict[str, dict] = {
    "default": {},
    "raycast": {"render": {"backend": "raycast"}},
    "raster-explicit": {"render": {"backend": "raster"}},
    "threads": {"render": {"threads": 3}},
    "outside-paths": {"scenes": {"allow_outside_paths": True}},
    "max-triangles": {"scenes": {"max_triangles": 1000}},
    "draw-random": {"scenes": {"draw": "random"}},
    "body-radius": {"poses": {"body_radius_m": 0.2}},
    "storeys": {"scenes": {"procedural": {"storeys": [1, 2], "room_size_m": [4.0, 6.0]}}},
    "stair-width": {"scenes": {"procedural": {"stair_width_m": 0.9}}},
    "atrium": {"scenes": {"procedural": {"atrium_probability": 0.3}}},
    "furniture-home": {"scenes": {"procedural": {"furniture_set": "home"}}},
    "photo": {"scenes": {"procedural": {"photo_texture_probability": 0.5}}},
    "move-bbox": {"labels": {"move_rule": "bbox"}},
    "count-voxels": {"labels": {"count": "voxels"}},
    "count-voxels-m": {"labels": {"count": "voxels", "count_voxel_m": 0.3}},
    "count-pixels-m": {"labels": {"count_voxel_m": 0.3}},
    "poses-file": {"poses": {"file": "/x/p.npz", "file_sha256": "ab" * 32}},
    "3d-fallback-image": {"labels": {"fallback_2d": "image"}},
    "2d": {"labels": {"mode": "2d"}},
    "2d-centre": {"labels": {"mode": "2d", "fallback_2d": "centre_row"}},
    "2d-image": {"labels": {"mode": "2d", "fallback_2d": "image"}},
    "proc-up-z": {"scenes": {"up_axis": "z"}},
    "proc-up-y": {"scenes": {"up_axis": "y"}},
    "proc-face": {"scenes": {"appearance": "face"}},
    "files": {"scenes": _FILES},
    "files-face": {"scenes": {**_FILES, "appearance": "face"}},
    "files-texture": {"scenes": {**_FILES, "appearance": "texture"}},
    "files-up-z": {"scenes": {**_FILES, "up_axis": "z"}},
    "files-up-y-face": {"scenes": {**_FILES, "up_axis": "y", "appearance": "face"}},
    "noise-off-tuned": {"camera": {"noise": {"depth_sigma0_m": 0.01, "rgb_full_well_e": 50.0}}},
    "noise-depth": {"camera": {"noise": {"depth": True}}},
    "noise-depth-tuned": {
        "camera": {"noise": {"depth": True, "depth_sigma0_m": 0.01, "rgb_full_well_e": 50.0}}
    },
    "noise-rgb": {"camera": {"noise": {"rgb": True, "edge_dropout": 0.5}}},
    "noise-exposure": {"camera": {"noise": {"exposure_s": 0.01}}},
    "noise-all": {"camera": {"noise": {"depth": True, "rgb": True, "exposure_s": 0.02}}},
    "flights-train-changed": {"flights": {"count": 3}, "train": {"epochs": 2}},
    "kx4": {"labels": {"kx": 4}},
    "raycast-all-first": {
        "render": {"backend": "raycast"},
        "scenes": {
            "allow_outside_paths": False,
            "max_triangles": 5000000,
            "draw": "cycle",
            "procedural": {
                "storeys": [1, 1],
                "stair_width_m": 0.8,
                "atrium_probability": 0.0,
                "furniture_set": "basic",
                "photo_texture_probability": 0.0,
            },
        },
        "poses": {"body_radius_m": 0.0},
        "labels": {"move_rule": "depth", "count": "pixels", "count_voxel_m": 0.2},
    },
}
"""Golden manifests, one per special case of the first release's settings."""

GOLDEN: dict[str, str] = {
    "default": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "raycast": "9a29da7ca167dabe9ac655449d1f558a285eaf85bff18c5a1981a1354b59bdd8",
    "raster-explicit": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "threads": "6221c29af24801434b9906e16266e0d0d4f241b8e5eccceab0b0dc47ebda0fff",
    "outside-paths": "cf0b95f0f09293745474b2dd82c754326905ecb0065b9fd2e5bc1291cda913e9",
    "max-triangles": "4f579e94c93557e694ff103555a6ea0aee6eceabb4db5b4333a011dbee89edc7",
    "draw-random": "73aeeb4f574c95ee6e8ef41810ce1cfe6286147d27e3cc4d6fe5010872b314d7",
    "body-radius": "e27eac9bbce27d0d45233f171dadca3159747a125e9c68dc16c46c13343d67a6",
    "storeys": "4867a7be9896841a26141474a1f365eaedde544585d373eb1e25165b38b3875d",
    "stair-width": "710105641a78028996d294956d6af42775cf1ea63e452eceb8384e42d57ab70c",
    "atrium": "c5f5d0c0bb64d6cc6ed3f629e89a63af612c3d15bdafeb2104dbee611605242c",
    "furniture-home": "b4415dfaee6d7d8048e8f86edcbc43534ec72623695984ea74542b1055a01b8e",
    "photo": "d1aa4acf83fe5c25cfb226232b89c3794124d36072c9f6fc1e3c2e55975c3ce6",
    "move-bbox": "c353ea16ca1db9688a49d8970cf6df6dc4474c4c33a9f4ab33cc1c538ca9841b",
    "count-voxels": "2f7492ff5a315d3ce8d8b6357b7fbf4b633d6d8104dd95a860075a3330e1afc0",
    "count-voxels-m": "53a9c3c2ff3137898dbb5e34e5490e9e2fbd3fbc9c1a1368bbc5a5376c9c15a0",
    "count-pixels-m": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "poses-file": "634774caac5ac7e0e17e3bfb7de8ab1be103b6528db2c560e87a3371a550f142",
    "3d-fallback-image": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "2d": "8f98d4d2c48fdb09587f47c284e28d5b7efd770a5ab901c95ff2c861a42a465d",
    "2d-centre": "8f98d4d2c48fdb09587f47c284e28d5b7efd770a5ab901c95ff2c861a42a465d",
    "2d-image": "1d1d4b33e4a95b802d2276419c515cf4e9c626688ec4b745b4df8094215369e2",
    "proc-up-z": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "proc-up-y": "d667aa56b47d9f88467f32ed8065d496f68e41b78b6de4e271161314491915f3",
    "proc-face": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "files": "f83616f0af18f192eda37ff96c86c1aa61831e2d8c650382cdd4cf969210c074",
    "files-face": "e5de0486bce746d9ae361ca587edcc6fa242152ea7f22dec54dbb93b227a320b",
    "files-texture": "f83616f0af18f192eda37ff96c86c1aa61831e2d8c650382cdd4cf969210c074",
    "files-up-z": "563e121b1b69261d1c574ef5c53e39c781d647c594f4376e3c2d4b99e902a844",
    "files-up-y-face": "2317d991313a1d4fe528a34822ad4c9d79d599cd35a4c00c4d1a98a68474c12a",
    "noise-off-tuned": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "noise-depth": "f11e4e4edf7999f03f89627d2c7c6477c8e75ca6968e98cbe5e11258c8ee7645",
    "noise-depth-tuned": "876eb736e38f9565fc1bdf60d2b82b7bd2768066b8860e05dbd1c1207e2b4451",
    "noise-rgb": "578f56cb9540c31bc9a7f9e16c6cc4c2c2b83930a7fca288445fa7eb9be073de",
    "noise-exposure": "f52fccfe0aa3e304a1f1b108331cb6a49bb232dc39a79e880f6fd7d171be7888",
    "noise-all": "7bc29b7a64332b76c1c2830821e23828172fa355464b607864d51ac4f1829eee",
    "flights-train-changed": "38af36c0b230e09a5829efbf4be6a5817b122fdb76d69ac9be9d45db37dbb683",
    "kx4": "aa80a5e69476b880be93f98b2f8c5842eb03659c1b1439808fd55846f7013aef",
    "raycast-all-first": "9a29da7ca167dabe9ac655449d1f558a285eaf85bff18c5a1981a1354b59bdd8",
}


def _table(name: str) -> dict:
    text = (ROOT / name).read_text()
    if name == "scenes/recipes/default.toml":  # a [scenes.procedural] table on its own
        return {"scenes": {"procedural": tomllib.loads(text)}}
    return tomllib.loads(text)


@pytest.mark.parametrize("name", sorted(CHECKED_IN))
def test_a_checked_in_manifest_keeps_its_hash(name):
    data = _table(name)
    assert parse_manifest(data).hash() == CHECKED_IN[name]
    located = "files" in data.get("scenes", {}) or "file" in data.get("poses", {})
    if not located and name.split("/")[0] in ("manifests", "examples"):
        # read as a run reads it: the same hash (no path there to make absolute)
        assert load_manifest(ROOT / name, check_files=False).hash() == CHECKED_IN[name]


@pytest.mark.parametrize("key", sorted(RECIPE_DERIVED))
def test_a_recipe_derived_manifest_keeps_its_hash(key):
    recipe_name, run = key.removeprefix("recipes/").split(":")
    seed, dynamics = run.split("-")
    recipe = load_recipe(ROOT / "recipes", recipe_name)
    assert recipe.flights is not None
    base = tomllib.loads((ROOT / recipe.flights.manifest).read_text())
    data = derived_manifest(base, recipe, int(seed), dynamics)
    assert parse_manifest(data).hash() == RECIPE_DERIVED[key]


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_a_golden_manifest_keeps_its_hash(name):
    assert parse_manifest(VARIANTS[name]).hash() == GOLDEN[name]
