"""The dataset card, ``OUT/README.md``, and its preview picture, ``OUT/preview.png``.

Written with the index (:func:`datafactory.pipeline.write_dataset_index`) by every run, in
the Hugging Face dataset-card layout: YAML front matter (features, splits, sizes, licence),
then text: what the data is, the manifest and its hash, the counts, the size on disk, the
scenes with their source and licence, the arrays (from :data:`datafactory.io.schema.ARRAYS`),
how to load it, a preview. It lists only the shards the index lists, so nothing that is
incomplete; both files are written atomically (one PUT on an object store).

The scene split, the run index's ``"split": {"train": [...], "validation": [...]}``, is
:func:`datafactory.io.split.scene_split` (re-exported here): seeded by the run seed, so
every run of a manifest splits the same, and training uses it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from datafactory.io.location import Location, is_remote, write_bytes_atomic
from datafactory.io.rundir import INDEX
from datafactory.io.schema import ARRAYS, SCHEMA, ArraySpec
from datafactory.io.split import SPLIT_SAMPLE as SPLIT_SAMPLE
from datafactory.io.split import VALIDATION_FRACTION as VALIDATION_FRACTION
from datafactory.io.split import scene_split as scene_split
from datafactory.io.split import split_of
from datafactory.seeding import Stage

CARD = "README.md"
PREVIEW = "preview.png"
PREVIEW_SAMPLES = 4
PREVIEW_PX = 192
EXTRA_FEATURES = {
    "key": {"dtype": "string", "_type": "Value"},
    "shard_id": {"dtype": "int32", "_type": "Value"},
    "index": {"dtype": "int32", "_type": "Value"},
}
"""Columns an export adds before the arrays: ``shard-NNNNN/IIIIII``, the shard, the sample in it."""


# -- features, as Hugging Face datasets names them (the Parquet export's columns) ----------


def hf_feature(sp: ArraySpec, shape: tuple[int, ...]) -> dict:
    """The ``datasets`` feature (``Features.to_dict()`` form) of one sample's slice of an
    array: an image for (H, W, 3) uint8, a list of images for candidate views, a value, or
    fixed-length lists (a matrix is a list of rows, so the features carry its shape).
    ``shape`` is the slice's shape (per-shard arrays: the whole array, in every row)."""
    if sp.dims[-3:] == ("y", "x", "channel") and sp.dtype == "uint8":
        image = {"_type": "Image"}
        return image if len(shape) == 3 else {"feature": image, "_type": "List"}
    feature: dict = {"dtype": sp.dtype, "_type": "Value"}
    for length in reversed(shape):
        feature = {"feature": feature, "length": int(length), "_type": "List"}
    return feature


def hf_features(arrays: dict[str, dict]) -> dict[str, dict]:
    """Every column of a sample (``arrays``: a shard manifest's ``"arrays"``, name -> shape,
    dtype), the :data:`EXTRA_FEATURES` first, then the arrays in the schema's order."""
    out = dict(EXTRA_FEATURES)
    for sp in ARRAYS:
        if sp.name in arrays:
            shape = tuple(arrays[sp.name]["shape"])
            out[sp.name] = hf_feature(sp, shape[1:] if sp.per_sample else shape)
    return out


def _yaml_type(f: dict) -> dict:
    """A feature in the YAML form ``datasets`` writes in a card (``_to_yaml_list``)."""
    t = f["_type"]
    if t == "Image":
        return {"dtype": "image"}
    if t == "Value":
        return {"dtype": f["dtype"]}
    inner = _yaml_type(f["feature"])
    entry: dict = {"list": inner["dtype"] if list(inner) == ["dtype"] else inner}
    if "length" in f:
        entry["length"] = f["length"]
    return entry


def _yaml_feature(name: str, f: dict) -> dict:
    return {"name": name, **_yaml_type(f)}


def yaml_features(features: dict[str, dict]) -> list[dict]:
    return [_yaml_feature(k, v) for k, v in features.items()]


# -- sizes ---------------------------------------------------------------------------------


def tree_bytes(path: Location) -> int:
    """Bytes of every file under ``path`` (a file: its size; missing: 0)."""
    if is_remote(path):
        if not path.exists():
            return 0
        return int(path.fs.du(path.path, total=True))
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def _size_category(n: int) -> str:
    for top, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if n < top:
            return name
    return "100K<n<1M" if n < 1_000_000 else "1M<n<10M"


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n < 2**30 else f"{n / 2**30:.2f} GiB"


# -- the scenes ----------------------------------------------------------------------------


def scene_sources(man: dict, n_scenes: int) -> list[tuple[str, str]]:
    """(source, licence) of each scene: an imported file as the manifest names it, or a
    procedural scene and its seed tuple."""
    sc = man.get("scenes", {})
    files = sc.get("files") or []
    seed = man.get("run", {}).get("seed")
    photos = float(sc.get("procedural", {}).get("photo_texture_probability", 0) or 0) > 0
    out = []
    for sid in range(n_scenes):
        if files:
            out.append(
                (
                    f"imported file `{files[sid]}`",
                    "as the file's own licence: not recorded by datafactory; state it here "
                    "before sharing",
                )
            )
        else:
            lic = "generated (no third-party geometry)" + (
                "; photo textures from scikit-image's sample images (skimage.data)"
                if photos
                else ""
            )
            out.append((f"procedural, seed ({seed}, {int(Stage.SCENE)}, {sid}, 0)", lic))
    return out


# -- the preview picture -------------------------------------------------------------------


def _cross(img: np.ndarray, p: np.ndarray, s: float, bgr: tuple[int, int, int]) -> None:
    import cv2

    if np.all(np.isfinite(p)):
        c = (int(round((p[0] + 0.5) * s - 0.5)), int(round((p[1] + 0.5) * s - 0.5)))
        cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 20, 4, cv2.LINE_AA)
        cv2.drawMarker(img, c, bgr, cv2.MARKER_CROSS, 18, 2, cv2.LINE_AA)


def preview_png(samples: list[dict[str, np.ndarray]]) -> bytes:
    """A PNG of one row per sample: RGB with the Goto (green) and Lookat (azure) pixels
    crossed, and depth (turbo colours, black = no hit)."""
    import cv2

    rows = []
    for smp in samples:
        rgb = np.ascontiguousarray(smp["rgb"][..., ::-1])
        h, w = rgb.shape[:2]
        s = PREVIEW_PX / h
        size = (int(round(w * s)), PREVIEW_PX)
        left = cv2.resize(rgb, size, interpolation=cv2.INTER_NEAREST)
        if "goto" in smp:
            _cross(left, smp["goto"], s, (60, 220, 60))
            _cross(left, smp["lookat"], s, (255, 170, 0))
        d = np.asarray(smp["depth"], np.float64)
        top = d.max() if d.max() > 0 else 1.0
        dep = cv2.applyColorMap(np.clip(d / top * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        dep[d <= 0] = 0
        right = cv2.resize(dep, size, interpolation=cv2.INTER_NEAREST)
        gap = np.full((PREVIEW_PX, 4, 3), 255, np.uint8)
        rows.append(np.concatenate([left, gap, right], axis=1))
        rows.append(np.full((4, rows[-1].shape[1], 3), 255, np.uint8))
    ok, buf = cv2.imencode(".png", np.concatenate(rows[:-1], axis=0))
    assert ok
    return buf.tobytes()


def preview_samples(out: Location, index: dict) -> list[dict[str, np.ndarray]]:
    """The first sample of up to :data:`PREVIEW_SAMPLES` listed shards, one per scene first."""
    from datafactory.io.shard import open_group, read_array

    shards = index["shards"]
    seen: set[int] = set()
    picked: list[dict] = []
    rest: list[dict] = []
    for s in shards:
        scene = s.get("scene_id")
        (picked if scene not in seen else rest).append(s)
        seen.add(scene)
    chosen = (picked + rest)[:PREVIEW_SAMPLES]
    samples: list[dict[str, np.ndarray]] = []
    for s in sorted(chosen, key=lambda s: s["shard_id"]):
        g = open_group(out / s["path"])
        keys = set(g.array_keys())
        names = [k for k in ("rgb", "depth", "goto", "lookat") if k in keys]
        samples.append({k: read_array(g, k, 0) for k in names})
    return samples


# -- the card ------------------------------------------------------------------------------


def _poses_text(poses: dict) -> str:
    """Where the poses came from: drawn (the sampler's bounds) or a poses file."""
    if poses.get("file"):
        sha = str(poses.get("file_sha256") or "?")[:12]
        return (
            f"read from the poses file `{Path(str(poses['file'])).name}` (sha256 {sha}...; "
            "e.g. the states a pilot flew, `datafactory poses`), not drawn"
        )
    free = max(float(poses.get("clearance_m", 0.3)), float(poses.get("body_radius_m", 0.0)))
    return (
        f"drawn uniformly in free space at least {free} m from every "
        f"surface, pitch {poses.get('pitch_deg', '?')} and roll {poses.get('roll_deg', '?')} "
        "degrees"
    )


def _labels_text(lab: dict) -> str:
    if not lab.get("enabled", True):
        return "none (captures only)"
    ky = 1 if lab.get("mode") == "2d" else lab.get("ky")
    count = (
        f"unseen surface voxels of {lab.get('count_voxel_m')} m"
        if lab.get("count") == "voxels"
        else "unseen pixels"
    )
    return (
        f"method {lab.get('method')!r}, mode {lab.get('mode')!r}, a {lab.get('kx')}x{ky} "
        f"candidate grid, step {lab.get('step_m')} m, N counts {count}, non-exposing below "
        f"{lab.get('non_exposing_fraction')} of the image"
    )


def sensor_text(noise: dict) -> str | None:
    """What the sensor models of ``[camera.noise]`` (resolved) did to the stored captures,
    with their formulas and parameters (:mod:`datafactory.render.sensor`); None when every
    model is off (the captures are the exact renders)."""
    parts = []
    if noise.get("depth"):
        parts.append(
            "depth: axial Gaussian noise of std sigma(z) = "
            f"{noise.get('depth_sigma0_m')} m + {noise.get('depth_sigma_k_per_m')} /m x "
            f"(z - {noise.get('depth_z0_m')} m)^2 (z along the optical axis; Nguyen et al. "
            "2012's Kinect model at the defaults), and no return (0) on the far side of "
            "depth edges (a 4-neighbour nearer than the surface predicts by more than "
            f"{noise.get('edge_jump_rel')} in relative inverse depth, "
            f"with probability {noise.get('edge_dropout')}) and at grazing incidence "
            f"(probability rising linearly from 0 at {noise.get('grazing_start_deg')} to 1 "
            "at 90 degrees)"
        )
    if noise.get("rgb"):
        parts.append(
            "RGB: shot noise (Poisson, "
            f"{noise.get('rgb_full_well_e')} electrons at white) and Gaussian read noise "
            f"({noise.get('rgb_read_noise_e')} electrons) in linear light, std(x) = sqrt(x FW "
            "+ r^2) / FW, then sRGB encoded and rounded to 8 bits"
        )
    if float(noise.get("exposure_s", 0.0) or 0.0) > 0:
        parts.append(
            f"motion blur over a {noise.get('exposure_s')} s exposure (none here: the "
            "factory's camera is still)"
        )
    if not parts:
        return None
    return (
        "; ".join(parts)
        + ". The labels were computed from the exact depth (rendered again by `datafactory "
        "label`); the stored `rgb` and `depth` are the noisy observation"
    )


def card_text(
    index: dict,
    records: list[dict],
    shard_bytes: dict[int, int],
    scene_bytes: int,
    preview: bool,
) -> str:
    """The text of ``README.md`` (pure: everything it says is in its arguments).

    ``records``: the shard manifests of the shards the index lists; ``shard_bytes``: bytes
    on disk of each of them (group and manifest), by shard id; ``scene_bytes``: of the
    scene files.
    """
    import yaml

    man = index["manifest"]
    name = index.get("name") or man.get("run", {}).get("name", "dataset")
    n = int(index["samples"])
    split = index.get("split")
    by_split = {"train": 0, "validation": 0}
    bytes_split = {"train": 0, "validation": 0}
    for r in records:
        which = split_of(index, r.get("scene_id", 0))
        by_split[which] += int(r["samples"])
        bytes_split[which] += int(shard_bytes.get(r["shard_id"], 0))
    arrays = records[0]["arrays"] if records else {}
    features = hf_features(arrays)
    on_disk = sum(shard_bytes.values())
    total = on_disk + scene_bytes
    splits = [
        {"name": k, "num_bytes": bytes_split[k], "num_examples": v}
        for k, v in by_split.items()
        if k == "train" or split
    ]
    front = {
        "pretty_name": f"datafactory {name}",
        "license": "unknown",
        "tags": ["synthetic", "drone", "exploration", "rgb-d", "gotonet", "datafactory"],
        "task_categories": ["robotics", "depth-estimation"],
        "size_categories": [_size_category(n)],
        "dataset_info": {
            "features": yaml_features(features),
            "splits": splits,
            "download_size": total,
            "dataset_size": total,
        },
    }
    cam, lab, run = man.get("camera", {}), man.get("labels", {}), man.get("run", {})
    scenes = index.get("scenes", {})
    per_scene: dict[int, int] = {}
    for r in records:
        per_scene[int(r.get("scene_id", 0))] = per_scene.get(int(r.get("scene_id", 0)), 0) + int(
            r["samples"]
        )
    shape_of = {"H": cam.get("height", "H"), "W": cam.get("width", "W")}
    if "candidate_pixels" in arrays:
        shape_of["K"] = arrays["candidate_pixels"]["shape"][0]

    def shape(sp: ArraySpec) -> str:
        dims = [str(shape_of.get(s, s)) if isinstance(s, str) else str(s) for s in sp.shape]
        return "(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")"

    lines = [
        "---",
        yaml.safe_dump(front, sort_keys=False, width=100).rstrip(),
        "---",
        "",
        f"# datafactory {name}",
        "",
        f"Synthetic indoor RGB-D captures with **Goto** and **Lookat** labels for learned drone "
        f"exploration (GoToNet), made by datafactory "
        f"(code {index.get('code_version', '?')}) without Unreal or AirSim. Each sample is a "
        f"{cam.get('width')}x{cam.get('height')} pinhole view ({cam.get('fov_deg')}° horizontal "
        f"field of view) from a collision-free pose in a scene, its depth in metres along each "
        "pixel's ray (0 = no hit), the camera pose, and, when labelled, the candidate moves' "
        "unseen-surface counts and the Goto and Lookat pixels they give.",
        "",
        "## Manifest",
        "",
        f"- manifest hash: `{index.get('manifest_hash', '?')}` (sha256 of the resolved manifest; "
        f"the whole manifest is in `{INDEX}` under `manifest`)",
        f"- run seed: {run.get('seed')}; every sample's seed tuple is in its shard's manifest "
        "(`shards/shard-NNNNN.manifest.json`)",
        f"- poses: {_poses_text(man.get('poses', {}))}",
        f"- labels: {_labels_text(lab)}",
        f"- render backend: {man.get('render', {}).get('backend', '?')}",
    ]
    sensor = sensor_text(cam.get("noise") or {})
    if sensor is not None:  # a card of exact captures reads as before
        lines.append(f"- sensor noise (`[camera.noise]`): {sensor}")
    lines += [
        "",
        "## Counts and size",
        "",
        f"- {n} samples in {len(records)} shards, {len(scenes)} scenes",
    ]
    if split:
        lines.append(
            f"- split by scene (seeded by the run seed; `{INDEX}` `split`): train "
            f"{by_split['train']} samples from scenes {split['train']}, validation "
            f"{by_split['validation']} samples from scenes {split['validation']}"
        )
    else:
        lines.append("- no split by scene (one scene): every sample is in train")
    lines += [
        f"- size on disk: {_mib(total)} ({_mib(on_disk)} of shards, "
        f"{_mib(scene_bytes)} of scene meshes)",
        "",
        "## Scenes",
        "",
        "| scene | samples | source | licence |",
        "| --- | --- | --- | --- |",
    ]
    for sid, (src, lic) in enumerate(scene_sources(man, len(scenes))):
        lines.append(f"| {sid} | {per_scene.get(sid, 0)} | {src} | {lic} |")
    lines += [
        "",
        "## Arrays",
        "",
        "Each shard (`shards/shard-NNNNN.zarr`) is a Zarr v3 group; every array carries "
        "`dimension_names` and its `units`, `frame` and `description` as attributes, and the "
        "group the camera model and the label method. Conventions: OpenCV camera frame (x "
        "right, y down, z forward), poses `T_world_cam`, world z up, pixel centres at integer "
        "coordinates.",
        "",
        "| array | shape | dtype | units | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name_ in [a.name for a in ARRAYS if a.name in arrays]:
        sp = SCHEMA[name_]
        lines.append(
            f"| `{sp.name}` | {shape(sp)} | {sp.dtype} | {sp.units or ''} | "
            f"{sp.description.replace('|', '/')} |"
        )
    lines += [
        "",
        "N is the number of samples in a shard; arrays without N are stored once per shard.",
        "",
        "## Loading",
        "",
        "```python",
        "import datafactory",
        'ds = datafactory.open_dataset(".")  # this folder, or its s3:// URL',
        'sample = ds[0]  # {"rgb": (H, W, 3) uint8, "depth": (H, W) float32 m, "goto": (2,) px, ...}',
        "```",
        "",
        "Each shard also opens in xarray with named dimensions and units: "
        '`xarray.open_zarr("shards/shard-00000.zarr", consolidated=False)`. '
        "`datafactory export . --to parquet` (or `webdataset`, `kubric`) writes the other "
        "formats; the Parquet export loads with "
        '`datasets.load_dataset("parquet", data_dir="export/parquet")`, with the features '
        "above.",
        "",
    ]
    if preview:
        lines += [
            "## Preview",
            "",
            "RGB with the Goto (green) and Lookat (azure) pixels, and depth (black = no hit), "
            "of the first sample of a few shards:",
            "",
            f"![preview]({PREVIEW})",
            "",
        ]
    return "\n".join(lines)


def write_card(out: Location, index: dict, records: list[dict]) -> Location:
    """``OUT/README.md`` (and ``OUT/preview.png`` when a shard is listed), atomically."""
    listed = {s["shard_id"] for s in index["shards"]}
    recs = sorted((r for r in records if r["shard_id"] in listed), key=lambda r: r["shard_id"])
    scene_of = {r["shard_id"]: r.get("scene_id") for r in recs}
    shard_bytes = {
        int(s["shard_id"]): tree_bytes(out / s["path"]) + tree_bytes(out / s["manifest"])
        for s in index["shards"]
    }
    scene_bytes = sum(
        tree_bytes(out / p) + tree_bytes(out / (str(p).removesuffix(".npz") + ".ply"))
        for p in index.get("scenes", {}).values()
    )
    preview = bool(index["shards"])
    if preview:
        shards = [{**s, "scene_id": scene_of.get(s["shard_id"])} for s in index["shards"]]
        png = preview_png(preview_samples(out, {**index, "shards": shards}))
        write_bytes_atomic(out / PREVIEW, png)
    path = out / CARD
    write_bytes_atomic(path, card_text(index, recs, shard_bytes, scene_bytes, preview).encode())
    return path


def read_card_front_matter(text: str) -> dict:
    """The YAML front matter of a card (for tests and tools)."""
    import yaml

    head, sep, _ = text.removeprefix("---\n").partition("\n---\n")
    if not sep:
        raise ValueError("no YAML front matter")
    return dict(yaml.safe_load(head))
