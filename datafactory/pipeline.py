"""One run: build the scenes, then map "make shard i" over shard ids, then index.

``make_shard`` is the unit an executor maps; it is a pure function of the plan
and the shard id (all randomness comes from ``rng_for(seed, stage, shard, sample)``),
so a shard is bit-identical whichever worker makes it, in whatever order.
"""

from __future__ import annotations

import tempfile
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.errors import SceneError, ShardError
from datafactory.io.atomic import remove_stale_tmp
from datafactory.io.card import write_card
from datafactory.io.dataset import Dataset
from datafactory.io.location import (
    Location,
    is_remote,
    local_copy,
    version_key,
    write_bytes_atomic,
)
from datafactory.io.rundir import RunDir
from datafactory.io.schema import group_attrs
from datafactory.io.shard import checksum_problems, read_manifest, write_shard
from datafactory.io.split import scene_split
from datafactory.labels import LabelConfig
from datafactory.labels.capture import label_capture
from datafactory.manifest import Manifest
from datafactory.posefile import PoseFile
from datafactory.render import Renderer, estimate_bytes, make_renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.seeding import Stage, rng_for, seed_tuple
from datafactory.types import F32, F64

if TYPE_CHECKING:
    from datafactory.stages.capture import Capture
from datafactory.version import code_version

Progress = Callable[[int], None]
"""Called with the number of samples just finished."""


@dataclass(frozen=True)
class RunPlan:
    """Everything a worker needs; small and picklable."""

    manifest: Manifest
    run_dir: RunDir
    scene_files: tuple[str, ...]
    manifest_hash: str
    code_version: str
    render_threads: int = 0

    @property
    def out(self) -> Location:
        return self.run_dir.root

    @property
    def shards_dir(self) -> Location:
        return self.run_dir.shards_dir

    @property
    def intrinsics(self) -> Intrinsics:
        c = self.manifest.camera
        return Intrinsics.from_fov(c.width, c.height, c.fov_deg)

    def scene_for_shard(self, shard_id: int) -> int:
        """The scene shard (or flight) ``shard_id`` uses (``[scenes] draw``)."""
        return scene_for_shard(self.manifest, shard_id, len(self.scene_files))


def scene_for_shard(man: Manifest, shard_id: int, n_scenes: int) -> int:
    """``[scenes] draw``: ``cycle`` is shard i -> scene i mod n; ``random`` draws it from
    ``rng_for(seed, Stage.SCENE, shard, 1)`` (the procedural scenes' own generators are
    ``(Stage.SCENE, scene, 0)``), so any machine gets the same scene for a shard."""
    if man.scenes.draw == "random":
        return int(rng_for(man.run.seed, Stage.SCENE, shard_id, SCENE_DRAW).integers(n_scenes))
    return shard_id % n_scenes


SCENE_DRAW = 1
"""The sample id of a shard's scene draw in its ``Stage.SCENE`` spawn key."""


def build_scene(man: Manifest, scene_id: int) -> SceneMesh:
    """The scene with this id: an imported file, or a procedural scene from its seed."""
    sc = man.scenes
    thr = man.labels.delta_e_threshold
    if sc.files:
        from datafactory.scenes.imported import load_mesh_file

        return load_mesh_file(
            sc.files[scene_id],
            sc.up_axis,
            sc.scale,
            red_threshold=thr,
            name=f"scene-{scene_id:05d}",
            appearance=sc.appearance,
            max_triangles=sc.max_triangles,
        )
    from datafactory.scenes.procedural import generate_scene

    rng = rng_for(man.run.seed, Stage.SCENE, scene_id)
    return generate_scene(sc.procedural, rng, name=f"scene-{scene_id:05d}", red_threshold=thr)


def prepare_scenes(
    man: Manifest,
    out: Location | RunDir,
    progress: Progress | None = None,
    built: dict[int, SceneMesh] | None = None,
) -> tuple[str, ...]:
    """Write every scene the run uses under ``OUT/scenes/`` (skipping ones already there);
    ``built``: scenes already built (by :func:`check_scene_files`), not built again."""
    rd = RunDir.at(out)
    rd.scenes_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(rd.scenes_dir)
    for old in (
        *rd.scenes_dir.glob("scene-*.tmp.ply"),
        *rd.scenes_dir.glob("scene-*.npz.tmp.npz"),
    ):
        old.unlink()  # interrupted writes of versions before io.atomic.tmp_name was used here
    paths = []
    for sid in range(man.scenes.n_scenes):
        p = rd.scene_path(sid)
        if not p.exists():
            save_scene((built or {}).get(sid) or build_scene(man, sid), p)
        elif not p.with_suffix(".ply").exists():  # killed between the .npz and its .ply
            save_scene(SceneMesh.load(local_copy(p)), p, ply_only=True)
        paths.append(f"scenes/{p.name}")
        if progress:
            progress(1)
    return tuple(paths)


def save_scene(scene: SceneMesh, path: Location, ply_only: bool = False) -> None:
    """``scene.save(path)`` (the .npz and its .ply), locally or to a URL: a remote scene is
    written locally, then uploaded, .npz first, each object in one atomic PUT."""
    if not is_remote(path):
        scene.save_ply(path.with_suffix(".ply")) if ply_only else scene.save(path)
        return
    with tempfile.TemporaryDirectory(prefix="datafactory-scene-") as tmp:
        local = Path(tmp) / path.name
        scene.save_ply(local.with_suffix(".ply")) if ply_only else scene.save(local)
        for suffix in (() if ply_only else (".npz",)) + (".ply",):
            if local.with_suffix(suffix).is_file():
                write_bytes_atomic(path.with_suffix(suffix), local.with_suffix(suffix).read_bytes())


def check_scene_files(man: Manifest, out: RunDir | None = None) -> dict[int, SceneMesh]:
    """Load every imported scene file not yet built into ``OUT/scenes/``, so that a bad file
    (not a mesh, no triangles, NaN vertices, a bad face index) is refused, naming it,
    before anything is written. A scene no camera fits in is refused too
    (:func:`check_usable`). Returns the scenes built (by id), for :func:`prepare_scenes`
    to save instead of building them again."""
    built = {
        sid: build_scene(man, sid)
        for sid in range(len(man.scenes.files))
        if out is None or not out.scene_path(sid).exists()
    }
    for sid, scene in built.items():
        check_usable(man, sid, scene)
    return built


def check_usable(man: Manifest, scene_id: int, scene: SceneMesh) -> None:
    """Refuse an imported scene in which the pose sampler could find no camera position:
    bounds that leave no room for ``[poses] clearance_m``, or not one free (clear and
    enclosed) position among :data:`CHECK_POINTS` uniform draws (what ``datafactory
    scenes --check`` reports as its pose acceptance rate).

    Raises
    ------
    SceneError
        Naming the file, what is wrong, and what to try.
    """
    from datafactory.stages.poses import free_space_mask

    name = man.scenes.files[scene_id]
    c = man.poses.clearance_m
    lo, hi = scene.bounds[0] + c, scene.bounds[1] - c
    if np.any(hi <= lo):
        size = " x ".join(f"{v:.3g}" for v in scene.bounds[1] - scene.bounds[0])
        raise SceneError(
            f"[scenes].files[{scene_id}] {name!r}: the scene is {size} m, no room for a camera "
            f"{c} m ([poses] clearance_m) from every surface; is it a whole room, in metres?"
        )
    r = make_renderer(man.render.backend, scene, threads=1)
    rng = rng_for(man.run.seed, Stage.SCENE, scene_id, CHECK_SAMPLE)
    pts = lo + rng.random((CHECK_POINTS, 3)) * (hi - lo)
    if not free_space_mask(r, pts, c)[1].any():
        raise SceneError(
            f"[scenes].files[{scene_id}] {name!r}: no free camera position in "
            f"{CHECK_POINTS} draws (clear of every surface by {c} m and enclosed); is the "
            "scene a closed room with its normals facing in? (`datafactory scenes --check` "
            "shows its pose acceptance rate)"
        )


CHECK_POINTS = 512
"""Uniform positions a scene check tests for free space (its pose acceptance rate)."""
CHECK_SAMPLE = 2
"""The sample id of a scene check's draws in its ``Stage.SCENE`` spawn key."""


def check_scene(man: Manifest, scene_id: int, threads: int = 0) -> dict:
    """What ``datafactory scenes --check`` prints of one scene: source, triangles, bounds,
    the up axis and units assumed, textured-face share, remapped colours, warnings, and the
    pose acceptance rate: the share of :data:`CHECK_POINTS` uniform positions in the scene's
    bounds (less the clearance) that are free camera positions, as the pose sampler tests
    them (clear of every surface, enclosed, facing front faces). Bounded time, whatever the
    scene; 0 means no pose would be found."""
    from datafactory.stages.poses import free_space_mask

    scene = build_scene(man, scene_id)
    info = scene.info
    r = make_renderer(man.render.backend, scene, threads=threads)
    rng = rng_for(man.run.seed, Stage.SCENE, scene_id, CHECK_SAMPLE)
    c = man.poses.clearance_m
    lo, hi = scene.bounds[0] + c, scene.bounds[1] - c
    accepted = 0.0
    if np.all(hi > lo):
        pts = lo + rng.random((CHECK_POINTS, 3)) * (hi - lo)
        accepted = float(free_space_mask(r, pts, c)[1].mean())
    textured = scene.textured_faces()
    return {
        "scene": scene_id,
        "source": info.get("source", "procedural") if scene.kind == "imported" else "procedural",
        "triangles": int(len(scene.faces)),
        "bounds_m": (scene.bounds.round(3) + 0.0).tolist(),  # no -0.0
        "up_axis": info.get("up_axis", "z"),
        "up_axis_why": info.get("up_axis_why", "procedural scenes are built z-up"),
        "units": info.get("units", "metres"),
        "textured_faces": float(textured.mean()),
        "textures": info.get("textures", []),
        "remapped_texels": int(info.get("remapped_texels", 0)),
        "remapped_vertex_colors": int(info.get("remapped_vertex_colors", 0)),
        "remapped_materials": int(info.get("remapped_materials", 0)),
        "warnings": list(info.get("warnings", [])),
        "pose_acceptance": accepted,
    }


def make_plan(
    man: Manifest,
    out: Location | RunDir,
    scene_files: tuple[str, ...],
    render_threads: int = 0,
    manifest_hash: str | None = None,
) -> RunPlan:
    """The plan of a run of ``man`` into ``out`` (``manifest_hash``: ``man.hash()``, when
    the caller has it already)."""
    return RunPlan(
        man,
        RunDir.at(out),
        scene_files,
        man.hash() if manifest_hash is None else manifest_hash,
        code_version(),
        render_threads,
    )


_SCENE_CACHE: OrderedDict[tuple, Renderer] = OrderedDict()
SCENE_CACHE_BYTES = 2 * 2**30
"""Memory the renderers kept per process may hold (:attr:`Renderer.nbytes`): Dask does not
pin a worker to one scene, so a cache avoids rebuilds on switches; the least recently
used are dropped past this (the one in use is always kept, however big)."""
SCENE_CACHE_SIZE = 16
"""... and at most this many (procedural scenes are a few MB each)."""


def renderer_for(plan: RunPlan, scene_id: int) -> Renderer:
    """A renderer per (run, scene, backend, threads, tolerances, camera), cached per process
    (LRU, bounded by :data:`SCENE_CACHE_BYTES` and :data:`SCENE_CACHE_SIZE`)."""
    lab = plan.manifest.labels
    path = plan.out / plan.scene_files[scene_id]
    if not path.is_file():
        raise SceneError(
            f"scene {scene_id}: file {path} is missing; run again to rebuild the scenes"
        )
    backend = plan.manifest.render.backend
    cone = texture_cone_rad(plan.intrinsics)
    key = (
        str(path),
        version_key(path),  # a regenerated (--force) scene file must not hit a stale entry
        backend,
        plan.render_threads,
        lab.paint_tolerance_m,
        lab.paint_tolerance_rel,
        cone,
    )
    r = _SCENE_CACHE.get(key)
    if r is None:
        scene = SceneMesh.load(local_copy(path))
        _evict(keep_bytes=SCENE_CACHE_BYTES - estimate_bytes(backend, scene))
        r = make_renderer(
            backend,
            scene,
            threads=plan.render_threads,
            paint_tol_m=lab.paint_tolerance_m,
            paint_tol_rel=lab.paint_tolerance_rel,
            texture_cone_rad=cone,
        )
        _SCENE_CACHE[key] = r
        _evict(keep_bytes=SCENE_CACHE_BYTES, keep_last=True)
    else:
        _SCENE_CACHE.move_to_end(key)
    return r


def texture_cone_rad(intr: Intrinsics) -> float:
    """The angle a pixel subtends at the image centre, radians (1 / fx, an exact division,
    so the same on every machine): a renderer's texture filter."""
    return 1.0 / float(intr.fx)


def _evict(keep_bytes: int, keep_last: bool = False) -> None:
    """Drop least recently used renderers until the rest hold at most ``keep_bytes`` and
    number at most :data:`SCENE_CACHE_SIZE` (``keep_last``: never the newest)."""
    floor = 1 if keep_last else 0
    while len(_SCENE_CACHE) > floor and (
        sum(r.nbytes for r in _SCENE_CACHE.values()) > keep_bytes
        or len(_SCENE_CACHE) > SCENE_CACHE_SIZE
    ):
        _SCENE_CACHE.popitem(last=False)


def shard_is_complete(plan: RunPlan, shard_id: int, check: bool = True) -> bool:
    """True when the shard's manifest exists, matches this run and its checksums verify."""
    zpath, mpath = plan.run_dir.shard_paths(shard_id)
    try:
        rec = read_manifest(mpath)
    except ShardError:  # a truncated or garbled manifest: the shard is made again
        return False
    if rec is None or rec.get("manifest_hash") != plan.manifest_hash:
        return False
    return not check or not checksum_problems(zpath, rec)


def spawn_keys(man: Manifest, shard_id: int, scene_id: int) -> dict[str, list[int]]:
    """The ``SeedSequence(run_seed, spawn_key=...)`` keys of every generator a shard's data
    came from: its poses, and its procedural scene (imported scenes draw nothing)."""
    keys: dict[str, list[int]] = {}
    if man.poses.file is None:  # poses read from a file draw nothing
        keys["poses"] = list(seed_tuple(man.run.seed, Stage.POSES, shard_id, 0)[1:])
    if not man.scenes.files:
        keys["scene"] = list(seed_tuple(man.run.seed, Stage.SCENE, scene_id, 0)[1:])
    if man.scenes.draw == "random":
        keys["scene_draw"] = list(seed_tuple(man.run.seed, Stage.SCENE, shard_id, SCENE_DRAW)[1:])
    if man.camera.noise.on:  # a prefix: sample i's sensor noise is (CAPTURE, shard, i)
        keys["sensor"] = [int(Stage.CAPTURE), int(shard_id)]
    return keys


def sensor_capture(man: Manifest, cap: Capture, intr: Intrinsics, shard_id: int) -> Capture:
    """``cap`` as the sensor reads it (``[camera.noise]``, :func:`datafactory.render.sensor.
    observe`): sample i's noise from ``rng_for(seed, Stage.CAPTURE, shard, i)``, so a shard's
    captures are the same whichever worker makes them. ``cap`` itself when every model is
    off. The factory's camera is still during its exposure, so it is never blurred.

    A shard stores this observation; its labels are computed from the exact capture
    (the simulator's depth, as the paper's labels are), so noise never changes a label."""
    cfg = man.camera.noise
    if not cfg.on:
        return cap
    from datafactory.render.sensor import observe
    from datafactory.stages.capture import Capture

    rgb, depth = [], []
    for i in range(len(cap.pose)):
        rng = rng_for(man.run.seed, Stage.CAPTURE, shard_id, i)
        c, d = observe(cap.rgb[i], cap.depth_m[i], intr, cap.pose[i, :3, :3], cfg, rng)
        rgb.append(c)
        depth.append(d)
    return Capture(np.stack(rgb), np.stack(depth), cap.pose)


def exact_capture(man: Manifest, renderer: Renderer, intr: Intrinsics, cap: Capture) -> Capture:
    """The exact capture behind a stored one: the stored one itself, or, when the shard
    stores a noisy observation (``[camera.noise]``), the views rendered again at its poses
    (the same bytes as the capture its labels were computed from)."""
    if not man.camera.noise.on:
        return cap
    from datafactory.stages.capture import capture

    return capture(renderer, intr, cap.pose)


_POSE_FILES: dict[tuple[str, str], PoseFile] = {}


def file_poses(man: Manifest, shard_id: int, scene_id: int, n: int) -> F64:
    """(n, 4, 4) shard ``shard_id``'s poses from ``[poses] file`` (read once per process):
    its scene's poses after those the earlier shards of that scene took
    (:func:`datafactory.posefile.shard_poses`)."""
    from datafactory.posefile import file_sha256, read_pose_file, shard_poses

    path, sha = man.poses.file, man.poses.file_sha256
    assert path is not None
    pf = _POSE_FILES.get((path, sha or ""))
    if pf is None:
        if sha is not None and file_sha256(Path(path)) != sha:
            raise SceneError(f"{path}: the poses file changed since the manifest was read")
        pf = _POSE_FILES[(path, sha or "")] = read_pose_file(Path(path))
    n_scenes = man.scenes.n_scenes
    earlier = sum(
        man.run.samples_in_shard(j)
        for j in range(shard_id)
        if scene_for_shard(man, j, n_scenes) == scene_id
    )
    return shard_poses(pf, shard_id, scene_id, n, earlier)


def check_pose_file(man: Manifest) -> str | None:
    """How the shards use ``[poses] file`` (one line; None without a file). Raises
    :class:`ManifestError` when a shard's scene has no pose in it (before any shard is
    made, rather than as many shard failures)."""
    from datafactory.errors import ManifestError
    from datafactory.posefile import read_pose_file

    if man.poses.file is None:
        return None
    n = man.scenes.n_scenes
    counts = read_pose_file(Path(man.poses.file)).counts(n)
    need = np.zeros(n, np.int64)
    for i in range(man.run.shards):
        need[scene_for_shard(man, i, n)] += man.run.samples_in_shard(i)
    empty = [int(s) for s in np.flatnonzero((need > 0) & (counts == 0))]
    if empty:
        more = f" (and {len(empty) - 8} more)" if len(empty) > 8 else ""
        raise ManifestError(
            f"[poses].file = {man.poses.file}: no pose in scene(s) "
            f"{', '.join(map(str, empty[:8]))}{more}, which shards show; give every scene "
            "poses, or fewer scenes"
        )
    repeat = int(((need > counts) & (need > 0)).sum())
    return (
        f"[poses] file: {int(counts.sum())} poses in {int((counts > 0).sum())} scenes; the "
        f"shards take {int(need.sum())}"
        + (f", repeating the poses of {repeat} scene(s)" if repeat else ", none twice")
    )


def compute_shard(
    plan: RunPlan, shard_id: int, progress: Progress | None = None
) -> tuple[dict, dict]:
    """The arrays and metadata of one shard, in memory (no I/O but reading the scene)."""
    from datafactory.stages.capture import capture
    from datafactory.stages.poses import PoseDraws, sample_poses

    man = plan.manifest
    n = man.run.samples_in_shard(shard_id)
    intr = plan.intrinsics
    scene_id = plan.scene_for_shard(shard_id)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    renderer = renderer_for(plan, scene_id)
    timings["scene_load_s"] = time.perf_counter() - t0
    if renderer.scene.vertices.size == 0:
        raise SceneError(f"shard {shard_id}: scene {scene_id} is empty")

    t0 = time.perf_counter()
    if man.poses.file is not None:
        draws = PoseDraws(file_poses(man, shard_id, scene_id, n), 0, 0)
    else:
        draws = sample_poses(
            renderer,
            renderer.scene.bounds,
            man.poses,
            n,
            rng_for(man.run.seed, Stage.POSES, shard_id),
        )
    timings["poses_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cap = capture(renderer, intr, draws.poses)
    seen = sensor_capture(man, cap, intr, shard_id)
    timings["capture_s"] = time.perf_counter() - t0
    arrays: dict[str, np.ndarray] = {
        "rgb": seen.rgb,
        "depth": seen.depth_m,
        "pose": cap.pose,
        "scene_id": np.full(n, scene_id, np.int32),
        "intrinsics": intr.K,
    }
    stats: dict = {"poses_rejected": draws.rejected}
    if man.labels.enabled:
        t0 = time.perf_counter()
        lab_arrays, lab_stats = label_capture(
            renderer, intr, cap, LabelConfig.of(man), progress=progress
        )
        timings["label_s"] = time.perf_counter() - t0
        arrays.update(lab_arrays)
        stats.update(lab_stats)
    elif progress:
        progress(n)
    meta = {
        "manifest_hash": plan.manifest_hash,
        "code_version": plan.code_version,
        "seed": {
            "run_seed": man.run.seed,
            "spawn_keys": spawn_keys(man, shard_id, scene_id),
            "stages": {s.name.lower(): int(s) for s in Stage},
        },
        "scene_id": scene_id,
        "scene_file": plan.scene_files[scene_id],
        "samples": n,
        "counts": stats,
        "timings": timings,
    }
    return arrays, meta


def worker_stats() -> dict:
    """The process that made a shard: pid, peak RSS so far (MiB) and when it finished (epoch s)."""
    import os
    import resource

    # VmHWM, this process's own peak: ru_maxrss survives exec, so a spawned Dask worker
    # would report its parent's peak when that is higher.
    try:
        with open("/proc/self/status") as fh:
            rss_kib = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {"pid": os.getpid(), "peak_rss_mib": round(rss_kib / 1024.0, 1), "finished": time.time()}


def make_shard(plan: RunPlan, shard_id: int, progress: Progress | None = None) -> dict:
    """Compute and write one shard; returns its manifest record."""
    t0 = time.perf_counter()
    arrays, meta = compute_shard(plan, shard_id, progress)
    t1 = time.perf_counter()
    meta["timings"]["compute_s"] = t1 - t0
    meta["worker"] = worker_stats()
    record = write_shard(plan.shards_dir, shard_id, arrays, meta, group_attrs(plan.manifest))
    record["timings"]["write_s"] = time.perf_counter() - t1
    return record


def relabel_shard(plan: RunPlan, shard_id: int, progress: Progress | None = None) -> dict:
    """(Re)compute the labels of one complete shard from its stored captures and rewrite
    it (``datafactory label``); returns its manifest record.

    The captures are the shard's own (rendered again from its poses when it stores a
    noisy observation: :func:`exact_capture`), so the labels equal those of a run that
    labelled it from the start; the record keeps the shard's metadata, adding the label
    counts.
    """
    from datafactory.io.shard import open_shard, read_array
    from datafactory.stages.capture import Capture

    group = open_shard(plan.shards_dir, shard_id)
    arrays = {k: read_array(group, k) for k in group.array_keys()}
    renderer = renderer_for(plan, int(arrays["scene_id"][0]))
    stored = Capture(arrays["rgb"], arrays["depth"], arrays["pose"])
    cap = exact_capture(plan.manifest, renderer, plan.intrinsics, stored)
    lab, stats = label_capture(
        renderer, plan.intrinsics, cap, LabelConfig.of(plan.manifest), progress=progress
    )
    arrays.update(lab)
    rec = read_manifest(plan.run_dir.shard_paths(shard_id)[1]) or {}
    meta = {k: v for k, v in rec.items() if k not in ("format", "shard_id", "path", "arrays")}
    meta["counts"] = {**meta.get("counts", {}), **stats}
    meta["stages"] = sorted({*meta.get("stages", ["capture"]), "label"})
    return write_shard(plan.shards_dir, shard_id, arrays, meta, group_attrs(plan.manifest))


def write_dataset_index(plan: RunPlan, records: list[dict]) -> Location:
    """The run's index (:meth:`RunDir.write_index`): the resolved manifest, the scenes, the
    shards and the seeded scene split; then the dataset card, ``OUT/README.md``
    (:mod:`datafactory.io.card`)."""
    index = {
        "name": plan.manifest.run.name,
        "manifest": plan.manifest.resolved(),
        "manifest_hash": plan.manifest_hash,
        "code_version": plan.code_version,
        "scenes": {str(i): p for i, p in enumerate(plan.scene_files)},
        "shards": [RunDir.index_entry(r) for r in sorted(records, key=lambda r: r["shard_id"])],
        "samples": int(sum(r["samples"] for r in records)),
    }
    split = scene_split(plan.manifest.run.seed, list(range(len(plan.scene_files))))
    if split is not None:
        index["split"] = split
    path = plan.run_dir.write_index(index)
    write_card(plan.out, index, records)  # the card lists what the index lists
    return path


class FinishedRun:
    """A finished run directory opened for reading: its dataset, manifest, plan, camera
    and scene renderers (used by the audits' driver, the QA report and the per-stage
    inspection commands).

    ``render_threads``: ray-cast threads of the renderers it makes (0 = all cores).
    """

    def __init__(self, root: Location | str | RunDir, render_threads: int = 0) -> None:
        self.run_dir = RunDir.at(root)
        self.root = self.run_dir.root
        self.ds: Dataset = Dataset(self.run_dir)
        self.man: Manifest = self.run_dir.manifest(self.ds.index)
        self.plan = make_plan(
            self.man, self.run_dir, RunDir.scene_files(self.ds.index), render_threads
        )
        self.intr: Intrinsics = self.plan.intrinsics

    def renderer(self, scene_id: int) -> Renderer:
        return renderer_for(self.plan, int(scene_id))

    def samples(self, n: int) -> list[int]:
        """The first ``n`` samples in dataset order (deterministic)."""
        return list(range(min(int(n), len(self.ds))))

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i``'s arrays, or a clear error naming the valid range."""
        if not 0 <= i < len(self.ds):
            raise ShardError(f"--sample {i}: the run has samples 0..{len(self.ds) - 1}")
        return self.ds[i]

    def capture(self, i: int) -> tuple[int, F32, Pose]:
        """(scene id, (H, W) float32 exact depth, capture pose) of sample ``i``: the depth
        its labels were computed from (rendered again when the run stores a noisy
        observation, ``[camera.noise] depth``)."""
        s = self.ds.get(i, ("scene_id", "depth", "pose"))
        scene_id, pose = int(s["scene_id"]), Pose(np.asarray(s["pose"]))
        if self.man.camera.noise.depth:
            return scene_id, self.renderer(scene_id).render_depth(self.intr, pose), pose
        return scene_id, np.asarray(s["depth"], np.float32), pose

    def write_audit(self, name: str, arrays: dict[str, np.ndarray], summary: dict) -> None:
        self.run_dir.write_audit(name, arrays, summary)


_OPEN: dict[tuple[str, str, int], FinishedRun] = {}


def open_run_cached(root: RunDir, render_threads: int) -> FinishedRun:
    """The run opened once per process (keyed by its index's text, so a run made again
    under the same path, whose index is rewritten, is opened again)."""
    key = (str(root), root.index_path.read_text(), render_threads)
    run = _OPEN.get(key)
    if run is None:
        _OPEN.clear()
        run = _OPEN[key] = FinishedRun(root, render_threads)
    return run
