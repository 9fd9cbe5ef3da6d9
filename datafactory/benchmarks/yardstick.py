"""The bench's yardstick: one single-thread 224 x 224 ray-cast RGB-D frame of a furnished
room, timed in the same run as the figures it divides, so that a sample's cost reads in
frames whatever else the machine is doing.

``frames a sample`` = ``workers / samples_per_s / yardstick_s``: the worker-seconds one
sample takes, in yardstick frames (a 2-worker run at 20 samples/s against a 13 ms frame is
7.7 frames a sample). Load slows the frame and the factory alike, so the ratio moves less
than either; it is measured before and after the throughput runs, and the median of both
rounds is the one reported.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

FRAMES_PER_ROUND = 24
"""Frames a yardstick round times (the first shard's poses, repeated)."""


def yardstick_times(plan, n_poses: int = 8, frames: int = FRAMES_PER_ROUND) -> list[float]:
    """Seconds of each of ``frames`` ray-cast frames (:class:`RaycastRenderer`, one thread,
    the run's camera) of the first shard's scene from its first ``n_poses`` sampled poses;
    the first frame, which loads the BVH's caches, is drawn before the clock."""
    from datafactory.camera import Pose
    from datafactory.pipeline import renderer_for
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.poses import sample_poses

    man = plan.manifest
    plan1 = replace(plan, render_threads=1)
    scene = renderer_for(plan1, plan1.scene_for_shard(0)).scene
    from datafactory.render.raycast import RaycastRenderer

    r = RaycastRenderer(scene, threads=1)
    poses = sample_poses(
        r, scene.bounds, man.poses, n_poses, rng_for(man.run.seed, Stage.POSES, 0)
    ).poses
    intr = plan1.intrinsics
    r.render(intr, Pose(poses[0]))
    out = []
    for i in range(frames):
        t0 = time.perf_counter()
        r.render(intr, Pose(poses[i % len(poses)]))
        out.append(time.perf_counter() - t0)
    return out


def frames_per_sample(samples_per_s: float, workers: int, yardstick_s: float) -> float:
    """Worker-seconds a sample takes, in yardstick frames (module doc)."""
    return float(workers / samples_per_s / yardstick_s)


def summary(rounds: list[list[float]]) -> dict:
    """The yardstick's median frame (seconds) over every round, and each round's median."""
    allf = [t for r in rounds for t in r]
    return {
        "seconds": statistics.median(allf) if allf else float("nan"),
        "rounds_median_s": [statistics.median(r) for r in rounds if r],
        "frames": len(allf),
        "frame": "raycast, 1 thread, RGB-D, the run's camera, the first shard's scene",
    }
