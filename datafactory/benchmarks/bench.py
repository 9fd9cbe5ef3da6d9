"""`datafactory bench`: what one sample costs, per stage, and how it scales with workers.

A fixed workload (64 samples = 8 shards x 8, K = 9, 224x224, the default procedural
scenes unless a manifest gives its own ``[scenes]``), measured ``repeats`` times;
every figure reported is the median over the repeats.

- Stage costs, in this process with one ray-cast thread, on the first
  ``stage_samples`` captures: capture, back-projection, painting (mesh and its BVH),
  the reference labeller's candidate renders and CIELAB counting, the default (fast)
  paint labeller, the geometric labeller (exact, and adaptive at the manifest's
  ``geometric_stride``, with its label error against the exact one on the same
  captures) and the dense audit (K = 81).
- Throughput: the 64 samples made by the Dask executor on a LocalCluster of 1 and
  of 2 single-threaded workers (cluster start and imports outside the clock, scenes
  built beforehand), the scaling efficiency sps(2) / (2 sps(1)), and a full
  ``run_dataset(workers=2)`` with the cluster start inside the clock.
- The yardstick (:mod:`~datafactory.benchmarks.yardstick`): one single-thread ray-cast
  RGB-D frame of the first scene, timed before and after the rest, so that every cost also
  reads in frames (``frames_per_sample``: worker-seconds a sample, in frames); also timed
  on the workers, and by the CPU clock (the workers' CPU seconds a sample, in the frame's).
- Peak RSS per worker (``ru_maxrss``, recorded in every shard manifest), first and
  last shard per worker, to show it does not grow with samples; bytes per sample.
"""

from __future__ import annotations

import functools
import json
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TypeVar, cast

import numpy as np

from datafactory.benchmarks.bench_table import print_table
from datafactory.benchmarks.yardstick import (
    cpu_seconds,
    frame_times,
    frames_per_sample,
    on_workers,
    yardstick_job,
)
from datafactory.benchmarks.yardstick import summary as yard_summary
from datafactory.config import derive
from datafactory.labels import LabelConfig, label_sample
from datafactory.manifest import Manifest
from datafactory.version import machine_info

SHARDS = 8
SAMPLES_PER_SHARD = 8
GRID = 3
SIZE = 224


def bench_manifest(base: Manifest | None = None) -> Manifest:
    """The fixed workload: 64 samples, K = 9, 224x224; ``base`` contributes its [scenes] only
    (each backend is then measured by :func:`with_backend`)."""
    man = Manifest()
    upd: dict = {
        "run": {
            "name": "bench",
            "seed": 0,
            "shards": SHARDS,
            "samples_per_shard": SAMPLES_PER_SHARD,
        },
        "camera": {"width": SIZE, "height": SIZE},
        "labels": {"kx": GRID, "ky": GRID, "mode": "3d"},
        # the audits are timed on their own (dense audit row); keep them out of samples/s
        "audit": {"density_samples": 0},
    }
    if base is not None:
        upd["scenes"] = base.scenes
    return derive(man, **upd)


def with_backend(man: Manifest, backend: str) -> Manifest:
    """``man`` rendered by ``backend``."""
    return derive(man, render={"backend": backend})


def machine() -> dict:
    """This machine (:func:`~datafactory.version.machine_info`) and its load now."""
    import os

    return {**machine_info(), "loadavg_at_start": [round(x, 2) for x in os.getloadavg()]}


T = TypeVar("T")


def _counter(frame, threshold: float) -> Callable[[], object]:
    """The reference ΔE count of one rendered candidate, as a thunk to time."""
    from datafactory.render.base import PAINT_RGB
    from datafactory.stages.count import count_unseen

    return lambda: count_unseen(frame.rgb, frame.depth_m > 0, PAINT_RGB, threshold)


def _timed(fn: Callable[[], T]) -> tuple[float, T]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def stage_costs(plan, n_samples: int) -> dict[str, float | None]:
    """Seconds per sample of each stage, on the first shard's captures, one thread."""
    from datafactory.camera import Pose
    from datafactory.pipeline import renderer_for
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.backproject import backproject_depth
    from datafactory.stages.candidates import candidate_pixels, candidate_poses, candidate_valid
    from datafactory.stages.capture import capture
    from datafactory.stages.paint import paint as paint_mesh
    from datafactory.stages.poses import sample_poses

    plan1 = replace(plan, render_threads=1)
    man = plan1.manifest
    intr = plan1.intrinsics
    cfg = man.labels
    paint_cfg = LabelConfig.of(man).with_labels(method="paint", store_candidate_rgb=False)
    r = renderer_for(plan1, plan1.scene_for_shard(0))
    draws = sample_poses(
        r, r.scene.bounds, man.poses, n_samples, rng_for(man.run.seed, Stage.POSES, 0)
    )
    capture_s, cap = _timed(lambda: capture(r, intr, draws.poses))
    bp = paint = renders = counting = fast = 0.0
    for i in range(n_samples):
        pose = Pose(cap.pose[i])
        bp += _timed(lambda: backproject_depth(cap.depth_m[i], intr, pose))[0]  # noqa: B023

        def painted():
            pm = paint_mesh(cap.depth_m[i], intr, pose, cfg)  # noqa: B023
            ov = r.make_overlay(pm.vertices, pm.faces)
            if r.culls_overlay:  # a paint BVH, built on first use: inside the clock
                ov.cast_t(np.zeros(3), np.array([[0.0, 0.0, 1.0]]))
            return ov

        dt, overlay = _timed(painted)
        paint += dt
        pixels = candidate_pixels(intr, *cfg.grid)
        valid = candidate_valid(cap.depth_m[i], pixels, cfg.step_m, man.poses.clearance_m)
        cposes = candidate_poses(pose, intr, pixels, cfg.step_m)
        for k in np.flatnonzero(valid):
            dt, frame = _timed(lambda: r.render(intr, Pose(cposes[k]), overlay))  # noqa: B023
            renders += dt
            counting += _timed(_counter(frame, cfg.delta_e_threshold))[0]
        fast += _timed(lambda: label_sample(r, intr, cap.depth_m[i], pose, paint_cfg))[0]  # noqa: B023
    n = float(n_samples)
    costs = {
        "capture": capture_s / n,
        "backproject": bp / n,
        "paint": paint / n,
        "candidate_renders": renders / n,
        "cielab_counting": counting / n,
        "label_reference": (paint + renders + counting) / n,
        "label_paint_fast": fast / n,
    }
    t: dict[str, float | None] = {**costs}
    t.update(_geometric_cost(r, intr, cap, man))
    t.update(_dense_cost(r, intr, cap, man))
    return t


def _geometric_cost(r, intr, cap, man: Manifest) -> dict[str, float | None]:
    """Seconds per sample of the geometric labeller, exact (stride 1) and adaptive (the
    manifest's ``geometric_stride``, 4 by default; 4 if the manifest says 1)."""
    stride = _adaptive_stride(man)
    out: dict[str, float | None] = {}
    for key, s in (("label_geometric_exact", 1), ("label_geometric", stride)):
        m = _with_stride(man, s)
        n = len(cap.pose)
        out[key] = (
            sum(
                _timed(lambda: _geometric(r, intr, cap.depth_m[i], cap.pose[i], m))[0]  # noqa: B023
                for i in range(n)
            )
            / n
        )
    return out


def _geometric(r, intr, depth, pose, man: Manifest, stats: dict | None = None):
    """The geometric labeller's labels (exact or adaptive by the manifest's stride),
    counting rays cast into ``stats``."""
    from datafactory.labels.base import label_sample as skeleton
    from datafactory.labels.geometric import Geometric

    return skeleton(Geometric(stats), r, intr, depth, pose, LabelConfig.of(man))


def _adaptive_stride(man: Manifest) -> int:
    """The stride the adaptive rows use: the manifest's, or 4 if it asks for exact (1)."""
    return man.labels.geometric_stride if man.labels.geometric_stride > 1 else 4


def _with_stride(man: Manifest, stride: int) -> Manifest:
    return derive(man, labels={"geometric_stride": stride})


def adaptive_error(plan, n_samples: int) -> dict:
    """How far the adaptive geometric labeller's labels are from the exact ones (not
    timed), on ``n_samples`` captures spread over the run's shards (so over its scenes):
    rays cast per pixel, and the Goto / Lookat distance (pixels) and unseen-count error
    per candidate, median and max."""
    from datafactory.pipeline import renderer_for
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.capture import capture
    from datafactory.stages.poses import sample_poses

    plan1 = replace(plan, render_threads=1)
    man, intr = plan1.manifest, plan1.intrinsics
    stride = _adaptive_stride(man)
    shards = max(1, min(man.run.shards, n_samples))
    per = [n_samples // shards + (s < n_samples % shards) for s in range(shards)]
    caps = []
    for shard, k in enumerate(per):
        r = renderer_for(plan1, plan1.scene_for_shard(shard))
        draws = sample_poses(
            r, r.scene.bounds, man.poses, k, rng_for(man.run.seed, Stage.POSES, shard)
        )
        c = capture(r, intr, draws.poses)
        caps += [(r, c.depth_m[i], c.pose[i]) for i in range(k)]
    st: dict = {}
    diff = LabelDiff()
    for r, depth, pose in caps:
        ex = _geometric(r, intr, depth, pose, _with_stride(man, 1))
        ad = _geometric(r, intr, depth, pose, _with_stride(man, stride), st)
        diff.add(ex, ad)
    return {
        "stride": stride,
        "samples": len(caps),
        "rays_per_pixel": st["rays"] / st["pixels"] if st.get("pixels") else None,
        **diff.summary(),
    }


def _mm(x: list) -> dict:
    """Median, min and max of ``x`` (None each when empty)."""
    if not x:
        return {"median": None, "min": None, "max": None}
    return {"median": float(np.median(x)), "min": float(np.min(x)), "max": float(np.max(x))}


class LabelDiff:
    """How far one labelling is from a reference, accumulated sample by sample: Goto and
    Lookat distance (pixels), non-exposing flag flips, unseen-count error per valid
    candidate (pixels and relative)."""

    def __init__(self) -> None:
        self.goto: list[float] = []
        self.lookat: list[float] = []
        self.count_abs: list[float] = []
        self.count_rel: list[float] = []
        self.flips = 0

    def add(self, ref, other) -> None:  # two SampleLabels
        self.goto.append(float(np.hypot(*(other.goto - ref.goto))))
        self.lookat.append(float(np.hypot(*(other.lookat - ref.lookat))))
        self.flips += int(other.non_exposing != ref.non_exposing)
        v = ref.candidate_valid
        d = np.abs(other.unseen_count[v].astype(np.int64) - ref.unseen_count[v])
        self.count_abs += d.tolist()
        self.count_rel += (d / np.maximum(ref.unseen_count[v], 1)).tolist()

    def summary(self) -> dict:
        return {
            "goto_px": _mm(self.goto),
            "lookat_px": _mm(self.lookat),
            "count_abs": _mm(self.count_abs),
            "count_rel": _mm(self.count_rel),
            "non_exposing_flips": self.flips,
        }


def backend_agreement(plan, n_samples: int, backend: str, reference: str = "raycast") -> dict:
    """How far ``backend``'s views and labels are from ``reference``'s (not timed), on
    ``n_samples`` captures spread over the run's shards: per capture view, the share of
    pixels both hit or both miss, and of the pixels both hit, the share whose depths agree
    to 1e-4 relative (a pixel on a silhouette may see different objects) and the median
    relative difference; per
    sample, the default labeller's Goto / Lookat distance (pixels), non-exposing flips and
    unseen-count error per candidate, median and max."""
    from datafactory.camera import Pose, pixel_rays
    from datafactory.pipeline import renderer_for
    from datafactory.render import make_renderer
    from datafactory.render.base import Views
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.capture import capture
    from datafactory.stages.poses import sample_poses

    plan1 = replace(plan, render_threads=1)
    man, intr = plan1.manifest, plan1.intrinsics
    cfg = LabelConfig.of(man)
    shards = max(1, min(man.run.shards, n_samples))
    per = [n_samples // shards + (s < n_samples % shards) for s in range(shards)]
    same, depth_close, depth_rel = [], [], []
    diff = LabelDiff()
    n = 0
    for shard, k in enumerate(per):
        ref = renderer_for(
            replace(plan1, manifest=with_backend(man, reference)), plan1.scene_for_shard(shard)
        )
        lab = plan1.manifest.labels
        other = make_renderer(
            backend,
            ref.scene,
            threads=1,
            paint_tol_m=lab.paint_tolerance_m,
            paint_tol_rel=lab.paint_tolerance_rel,
            texture_cone_rad=1.0 / float(intr.fx),
        )
        draws = sample_poses(
            ref, ref.scene.bounds, man.poses, k, rng_for(man.run.seed, Stage.POSES, shard)
        )
        c = capture(ref, intr, draws.poses)
        for i in range(k):
            pose = Pose(c.pose[i])
            dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
            want = ref.cast(pose.t, dirs)
            t = other.cast_t_shared(Views(intr, pose.R, pose.t[None]))[0]
            hit, got = np.isfinite(want.t_m), np.isfinite(t)
            same.append(float(np.mean(hit == got)))
            both = hit & got
            if both.any():
                rel = np.abs(t[both] - want.t_m[both]) / want.t_m[both]
                depth_close.append(float(np.mean(rel <= 1e-4)))
                depth_rel.append(float(np.median(rel)))
            a = label_sample(ref, intr, c.depth_m[i], c.pose[i], cfg)
            diff.add(a, label_sample(other, intr, c.depth_m[i], c.pose[i], cfg))
            n += 1

    return {
        "backend": backend,
        "reference": reference,
        "samples": n,
        "hit_agreement": _mm(same),
        "depth_within_1e-4": _mm(depth_close),
        "depth_rel_median": _mm(depth_rel),
        **diff.summary(),
    }


def _dense_cost(r, intr, cap, man: Manifest, n: int = 2) -> dict[str, float | None]:
    """K = 81: the default paint labeller at a 9x9 grid, and `audit density`'s own sample."""
    from datafactory.audits import AuditConfig
    from datafactory.audits.density import density_sample
    from datafactory.camera import Pose

    dense = derive(man, labels={"kx": 9, "ky": 9})
    paint81 = LabelConfig.of(dense).with_labels(method="paint", store_candidate_rgb=False)
    n = min(n, len(cap.pose))
    out: dict[str, float | None] = {}
    out["label_paint_fast_k81"] = (
        sum(
            _timed(lambda: label_sample(r, intr, cap.depth_m[i], cap.pose[i], paint81))[0]  # noqa: B023
            for i in range(n)
        )
        / n
    )

    for key, s in (
        ("label_geometric_exact_k81", 1),
        ("label_geometric_k81", man.labels.geometric_stride),
    ):
        m = _with_stride(dense, s)
        out[key] = (
            sum(
                _timed(lambda: _geometric(r, intr, cap.depth_m[i], cap.pose[i], m))[0]  # noqa: B023
                for i in range(n)
            )
            / n
        )
    acfg = AuditConfig.of(man)
    out["audit_density_sample"] = (
        sum(
            _timed(lambda: density_sample(r, intr, cap.depth_m[i], Pose(cap.pose[i]), acfg))[0]  # noqa: B023
            for i in range(n)
        )
        / n
    )
    return out


def _fresh_plan(man: Manifest, root: Path, name: str, scenes: Path):
    from datafactory.run import plan_run, write_run_state

    out = root / name
    shutil.rmtree(out, ignore_errors=True)
    write_run_state(man, out)  # OUT is datafactory's: it may hold the copied scenes
    shutil.copytree(scenes, out / "scenes")
    return plan_run(man, out)


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _warm_worker() -> int:
    import open3d  # noqa: F401
    import skimage.color  # noqa: F401
    import zarr  # noqa: F401

    import datafactory.labels.paint_fast  # noqa: F401
    import datafactory.pipeline  # noqa: F401
    from datafactory.render.raster import warm_up

    warm_up()  # load (or compile) the z-buffer's kernels outside the clock
    return 0


def throughput(
    man: Manifest, root: Path, scenes: Path, workers: int, repeats: int, job=None
) -> dict:
    """samples/s of the Dask executor's ``map_shards`` on ``workers`` single-threaded workers,
    per repeat; with a :class:`~datafactory.benchmarks.yardstick.YardstickJob`, the
    yardstick frame timed on the same workers at once, before and after the repeats."""
    from datafactory.executor.dask import dask_executor
    from datafactory.pipeline import make_shard

    runs = []
    frames: list[list[float]] = []
    with dask_executor(
        workers, n_tasks=man.run.shards, render_threads=man.render.threads
    ) as executor:
        executor.client.run(_warm_worker)
        cpu_frames: list[list[float]] = []
        if job is not None:
            frames.append(on_workers(executor.client, job))
            cpu_frames.append(on_workers(executor.client, job, cpu=True))
        for rep in range(repeats):
            plan = replace(
                _fresh_plan(man, root, f"w{workers}-r{rep}", scenes),
                render_threads=executor.render_threads,
            )
            cpu0 = cpu_seconds(executor.client)
            dt, recs = _timed(
                functools.partial(
                    executor.map_shards, plan, list(range(man.run.shards)), make_shard
                )
            )
            cpu1 = cpu_seconds(executor.client)
            n = sum(r["samples"] for r in recs)
            per_worker: dict[int, list[float]] = {}
            for rec in sorted(recs, key=lambda r: r.get("worker", {}).get("finished", 0.0)):
                w = rec.get("worker", {})
                if "pid" in w:
                    per_worker.setdefault(w["pid"], []).append(w["peak_rss_mib"])
            runs.append(
                {
                    "seconds": dt,
                    "samples": n,
                    "samples_per_s": n / dt,
                    "worker_cpu_s_per_sample": sum(cpu1[w] - cpu0[w] for w in cpu1) / n,
                    "write_s_per_sample": sum(r["timings"]["write_s"] for r in recs) / n,
                    "bytes_per_sample": _dir_bytes(plan.shards_dir) / n,
                    "peak_rss_mib_first_last": {
                        str(pid): [v[0], v[-1]] for pid, v in per_worker.items()
                    },
                    "peak_rss_mib_max": max((max(v) for v in per_worker.values()), default=None),
                }
            )
            shutil.rmtree(plan.out, ignore_errors=True)
        if job is not None:
            frames.append(on_workers(executor.client, job))
            cpu_frames.append(on_workers(executor.client, job, cpu=True))
    rates = [cast(float, r["samples_per_s"]) for r in runs]
    cpu = [cast(float, r["worker_cpu_s_per_sample"]) for r in runs]
    out: dict = {
        "runs": runs,
        "samples_per_s": statistics.median(rates),
        "worker_cpu_s_per_sample": statistics.median(cpu),
    }
    if job is not None:
        out["yardstick_on_workers"] = yard_summary(frames)
        out["yardstick_on_workers_cpu"] = yard_summary(cpu_frames)
    return out


def end_to_end(man: Manifest, root: Path, scenes: Path, workers: int, repeats: int) -> float:
    """Median samples/s of ``run_dataset(workers=N)``, the cluster start inside the clock."""
    from datafactory.progress import QuietProgress
    from datafactory.run import run_dataset, write_run_state

    sps = []
    for rep in range(repeats):
        out = root / f"e2e-r{rep}"
        shutil.rmtree(out, ignore_errors=True)
        write_run_state(man, out)  # OUT is datafactory's: it may hold the copied scenes
        shutil.copytree(scenes, out / "scenes")
        dt, res = _timed(
            functools.partial(
                run_dataset, man, out, workers=workers, progress_factory=QuietProgress
            )
        )
        sps.append(res["samples"] / dt)
        shutil.rmtree(out, ignore_errors=True)
    return statistics.median(sps)


def _backend_figures(
    man: Manifest,
    root: Path,
    scenes: Path,
    repeats: int,
    stage_samples: int,
    log: Callable[[str], None],
) -> dict:
    """Stage costs, throughput on 1 and 2 workers and the end-to-end run, for ``man``'s
    backend (medians over ``repeats``)."""
    from datafactory.render import prepare_backend
    from datafactory.run import plan_run

    b = man.render.backend
    prepare_backend(b)  # compiled kernels loaded outside the clock, as the workers do
    stages: list[dict] = []
    for rep in range(repeats):
        log(f"{b}: stage costs, repeat {rep + 1}/{repeats}")
        stages.append(stage_costs(plan_run(man, root / f"stages-{b}"), stage_samples))
    med = {
        k: (statistics.median(s[k] for s in stages) if stages[0][k] is not None else None)
        for k in stages[0]
    }
    tp = {}
    job = yardstick_job(plan_run(man, root / f"stages-{b}"))
    for w in (1, 2):
        log(f"{b}: throughput, {w} worker(s)")
        tp[w] = throughput(man, root, scenes, w, repeats, job)
    log(f"{b}: end to end, 2 workers")
    e2e = end_to_end(man, root, scenes, 2, repeats)
    med["write"] = statistics.median(r["write_s_per_sample"] for r in tp[2]["runs"])
    return {"med": med, "tp": tp, "e2e": e2e}


def _frames(tp: dict, e2e: float, frame_s: float) -> dict[str, float]:
    """Worker-seconds a sample takes, in yardstick frames (:mod:`.yardstick`): against the
    frame timed in this process, and (``*_on_workers``) against the frame timed on the
    same workers, at once, around the throughput runs."""
    out = {
        "workers_1": frames_per_sample(tp[1]["samples_per_s"], 1, frame_s),
        "workers_2": frames_per_sample(tp[2]["samples_per_s"], 2, frame_s),
        "run_dataset_workers_2": frames_per_sample(e2e, 2, frame_s),
    }
    for w in (1, 2):
        if "yardstick_on_workers" in tp[w]:
            ws = tp[w]["yardstick_on_workers"]["seconds"]
            out[f"workers_{w}_on_workers"] = frames_per_sample(tp[w]["samples_per_s"], w, ws)
            cs = tp[w]["yardstick_on_workers_cpu"]["seconds"]
            out[f"workers_{w}_cpu"] = tp[w]["worker_cpu_s_per_sample"] / cs
    return out


def run_bench(
    man: Manifest,
    repeats: int = 3,
    stage_samples: int = 8,
    workdir: Path | None = None,
    log: Callable[[str], None] = lambda s: None,
    adaptive_samples: int = 32,
    backends: tuple[str, ...] | None = None,
) -> dict:
    """Every figure of the benchmark (medians over ``repeats``), as a JSON-ready dict: for
    each of ``backends`` (the manifest's by default), and the top-level figures for the
    manifest's own backend (or the first)."""
    from datafactory.pipeline import prepare_scenes
    from datafactory.run import plan_run

    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="datafactory-bench-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        scenes_out = root / "scenes-cache"
        log("building scenes")
        prepare_scenes(man, scenes_out)
        scenes = scenes_out / "scenes"
        backends = tuple(backends or (man.render.backend,))
        primary = man.render.backend if man.render.backend in backends else backends[0]
        log("the yardstick frame")
        job = yardstick_job(plan_run(man, root / "stages"))
        yard = [frame_times(job)]
        per: dict[str, dict] = {}
        for b in backends:
            per[b] = _backend_figures(
                with_backend(man, b), root, scenes, repeats, stage_samples, log
            )
        log("the yardstick frame, again")
        yard.append(frame_times(job))
        ys = yard_summary(yard)
        frame_s = ys["seconds"]
        man = with_backend(man, primary)
        med, tp, e2e = per[primary]["med"], per[primary]["tp"], per[primary]["e2e"]
        log("adaptive geometric labeller against the exact one")
        adaptive = adaptive_error(plan_run(man, root / "stages"), adaptive_samples)
        agreement = {}
        for b in backends:
            if b != "raycast":
                log(f"the {b} backend's views and labels against the ray caster's")
                agreement[b] = backend_agreement(
                    plan_run(man, root / "stages"), adaptive_samples, b
                )
        s1, s2 = tp[1]["samples_per_s"], tp[2]["samples_per_s"]
        geo, fast, ref = med.get("label_geometric"), med["label_paint_fast"], med["label_reference"]
        geo_x = med.get("label_geometric_exact")
        return {
            "workload": {
                "samples": man.run.samples,
                "k": GRID * GRID,
                "width": SIZE,
                "height": SIZE,
                "scenes": man.scenes.n_scenes,
                "repeats": repeats,
                "stage_samples": stage_samples,
            },
            "machine": machine(),
            "yardstick": ys,
            "yardstick_on_workers": {
                f"workers_{w}": tp[w]["yardstick_on_workers"]
                for w in tp
                if "yardstick_on_workers" in tp[w]
            },
            "yardstick_on_workers_cpu": {
                f"workers_{w}": tp[w]["yardstick_on_workers_cpu"]
                for w in tp
                if "yardstick_on_workers_cpu" in tp[w]
            },
            "worker_cpu_s_per_sample": {
                f"workers_{w}": tp[w]["worker_cpu_s_per_sample"] for w in tp
            },
            "seconds_per_sample": med,
            "samples_per_s": {"workers_1": s1, "workers_2": s2, "run_dataset_workers_2": e2e},
            "frames_per_sample": _frames(tp, e2e, frame_s),
            "scaling_efficiency_1_to_2": s2 / (2.0 * s1),
            "geometric_speedup_vs_paint": (fast / geo) if geo else None,
            "geometric_exact_speedup_vs_paint": (fast / geo_x) if geo_x else None,
            "geometric_speedup_vs_reference_paint": (ref / geo) if geo else None,
            "geometric_adaptive": adaptive,
            "paint_fast_speedup_vs_reference": (ref / fast) if ref is not None else None,
            "peak_rss_mib_per_worker": {
                w: statistics.median(r["peak_rss_mib_max"] for r in tp[w]["runs"]) for w in tp
            },
            "peak_rss_mib_first_last_shard": {
                w: tp[w]["runs"][-1]["peak_rss_mib_first_last"] for w in tp
            },
            "bytes_per_sample": statistics.median(r["bytes_per_sample"] for r in tp[2]["runs"]),
            "runs": {f"workers_{w}": tp[w]["runs"] for w in tp},
            "backend": primary,
            "backends": {
                b: {
                    "seconds_per_sample": f["med"],
                    "samples_per_s": {
                        "workers_1": f["tp"][1]["samples_per_s"],
                        "workers_2": f["tp"][2]["samples_per_s"],
                        "run_dataset_workers_2": f["e2e"],
                    },
                    "frames_per_sample": _frames(f["tp"], f["e2e"], frame_s),
                }
                for b, f in per.items()
            },
            "backend_agreement": agreement,
        }
    finally:
        if workdir is None:
            shutil.rmtree(root, ignore_errors=True)


def main(
    manifest: Path | None = None,
    json_path: Path = Path("out/bench/bench.json"),
    repeats: int = 3,
    stage_samples: int = 8,
    adaptive_samples: int = 32,
    backends: tuple[str, ...] | None = None,
) -> dict:
    """``backends``: those compared (every registered backend by default)."""
    from datafactory.manifest import load_manifest
    from datafactory.render import BACKENDS

    man = bench_manifest(load_manifest(manifest) if manifest else None)
    from rich.console import Console

    console = Console(stderr=True)
    res = run_bench(
        man,
        repeats=repeats,
        stage_samples=stage_samples,
        adaptive_samples=adaptive_samples,
        log=lambda s: console.log(s),
        backends=tuple(backends or BACKENDS),
    )
    json_path = Path(json_path)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(res, indent=2, default=str))
    print_table(res)
    Console().print(f"wrote {json_path}")
    return res
