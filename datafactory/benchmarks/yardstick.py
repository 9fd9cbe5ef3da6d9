"""The bench's yardstick: one single-thread 224 x 224 ray-cast RGB-D frame of a furnished
room (:class:`~datafactory.render.raycast.RaycastRenderer`, one thread, the first shard's
scene and sampled poses), timed in the same run as the figures it divides, so that a
sample's cost reads in frames whatever else the machine is doing.

``frames a sample`` = ``workers / samples_per_s / frame_s``: the worker-seconds one sample
takes, in frames (2 workers at 20 samples/s against a 13 ms frame: 7.7 frames a sample).
The frame is timed two ways, both reported:

- in the bench's own process, before and after everything else (``yardstick``), while
  the workers are idle;
- on the workers themselves, all at once, before and after each throughput run
  (``yardstick_on_workers``): the frame under the very load the workers' samples meet.
  On a machine another job shares, two workers may get one core between them, which
  slows a sample and this frame alike but not the first frame.

And by the CPU clock (``frames_per_sample_cpu``): the CPU seconds the workers spent per
sample (:func:`cpu_seconds` before and after each run) over the CPU seconds of the frame
on the same workers; time another job takes from the cores counts in neither.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

import numpy as np

from datafactory.camera import Intrinsics
from datafactory.io.location import Location

FRAMES_PER_ROUND = 24
"""Frames a yardstick round times (the first shard's poses, repeated)."""


@dataclass(frozen=True)
class YardstickJob:
    """What a process needs to time the frame: the scene file, the camera and the poses
    ((P, 4, 4) float64 T_world_cam)."""

    scene_path: Location
    intr: Intrinsics
    poses: np.ndarray


def yardstick_job(plan, n_poses: int = 8) -> YardstickJob:
    """The first shard's scene and its first ``n_poses`` sampled poses."""
    from datafactory.pipeline import renderer_for
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.poses import sample_poses

    man = plan.manifest
    plan1 = replace(plan, render_threads=1)
    sid = plan1.scene_for_shard(0)
    r = renderer_for(plan1, sid)
    poses = sample_poses(
        r, r.scene.bounds, man.poses, n_poses, rng_for(man.run.seed, Stage.POSES, 0)
    ).poses
    return YardstickJob(plan1.out / plan1.scene_files[sid], plan1.intrinsics, poses)


def frame_times(
    job: YardstickJob, frames: int = FRAMES_PER_ROUND, cpu: bool = False
) -> list[float]:
    """Seconds of each of ``frames`` yardstick frames in this process (the first frame,
    which warms the BVH, is drawn before the clock): wall-clock seconds, or with ``cpu``
    this process's CPU seconds (``time.process_time``), which another job's share of the
    cores does not stretch."""
    clock = time.process_time if cpu else time.perf_counter
    from datafactory.camera import Pose
    from datafactory.io.location import local_copy
    from datafactory.render.raycast import RaycastRenderer
    from datafactory.scenes.mesh import SceneMesh

    r = RaycastRenderer(SceneMesh.load(local_copy(job.scene_path)), threads=1)
    r.render(job.intr, Pose(job.poses[0]))
    out = []
    for i in range(frames):
        t0 = clock()
        r.render(job.intr, Pose(job.poses[i % len(job.poses)]))
        out.append(clock() - t0)
    return out


def on_workers(client, job: YardstickJob, cpu: bool = False) -> list[float]:
    """:func:`frame_times` on every worker of a Dask ``client`` at once, all frames."""
    per = client.run(frame_times, job, cpu=cpu)
    return [t for w in sorted(per) for t in per[w]]


def cpu_seconds(client) -> dict[str, float]:
    """CPU seconds each worker process of a Dask ``client`` has used so far (all its
    threads: the shard's compute and its zarr writes)."""
    return client.run(time.process_time)


def frames_per_sample(samples_per_s: float, workers: int, frame_s: float) -> float:
    """Worker-seconds a sample takes, in yardstick frames (module doc)."""
    return float(workers / samples_per_s / frame_s)


def summary(rounds: list[list[float]]) -> dict:
    """The median frame (seconds) over every round, and each round's median."""
    allf = [t for r in rounds for t in r]
    return {
        "seconds": statistics.median(allf) if allf else float("nan"),
        "rounds_median_s": [statistics.median(r) for r in rounds if r],
        "frames": len(allf),
        "frame": "raycast, 1 thread, RGB-D, the run's camera, the first shard's scene",
    }
