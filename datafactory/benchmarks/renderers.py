"""Renderer choice by measurement: open3d RaycastingScene versus pybullet TinyRenderer.

``python -m datafactory.benchmarks.renderers`` renders the same procedural scene from
the same poses at 224x224 with both, and prints the median time per frame and how
far TinyRenderer's linearised z-buffer depth is from the exact ray depth.
"""

from __future__ import annotations

import json
import time

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.manifest import PosesSection
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.poses import sample_poses


def _pybullet_depth(scene, intr: Intrinsics, poses, near: float = 0.05, far: float = 50.0):
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=scene.vertices.tolist(),
            indices=scene.faces.reshape(-1).tolist(),
            physicsClientId=cid,
        )
        p.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=cid)
        fov = 90.0
        proj = p.computeProjectionMatrixFOV(
            fov, intr.width / intr.height, near, far, physicsClientId=cid
        )
        times, depths = [], []
        for T in poses:
            pose = Pose(T)
            eye = pose.t
            target = eye + pose.R @ [0, 0, 1]
            up = -(pose.R @ [0, 1, 0])
            view = p.computeViewMatrix(
                eye.tolist(), target.tolist(), up.tolist(), physicsClientId=cid
            )
            t0 = time.perf_counter()
            _, _, _, zbuf, _ = p.getCameraImage(
                intr.width,
                intr.height,
                view,
                proj,
                renderer=p.ER_TINY_RENDERER,
                physicsClientId=cid,
            )
            times.append(time.perf_counter() - t0)
            z = np.asarray(zbuf, np.float64).reshape(intr.height, intr.width)
            zlin = far * near / (far - (far - near) * z)  # OpenGL depth buffer -> z-depth
            depths.append(zlin / pixel_rays(intr)[..., 2])  # z-depth -> ray depth
        return np.array(times), np.stack(depths)
    finally:
        p.disconnect(cid)


def main(n: int = 20) -> dict:
    rng = np.random.default_rng(0)
    scene = generate_scene(ProceduralConfig(), rng)
    intr = Intrinsics.from_fov(224, 224, 90.0)
    r = RaycastRenderer(scene, threads=1)
    poses = sample_poses(r, scene.bounds, PosesSection(), n, rng).poses
    t_o3d, d_o3d = [], []
    for T in poses:
        t0 = time.perf_counter()
        f = r.render(intr, Pose(T))
        t_o3d.append(time.perf_counter() - t0)
        d_o3d.append(f.depth_m)
    t_pb, d_pb = _pybullet_depth(scene, intr, poses)
    err = np.abs(d_pb - np.stack(d_o3d))
    res = {
        "triangles": int(len(scene.faces)),
        "open3d_raycast_ms_per_frame_rgbd_median": 1e3 * float(np.median(t_o3d)),
        "pybullet_tinyrenderer_ms_per_frame_median": 1e3 * float(np.median(t_pb)),
        "tinyrenderer_depth_abs_err_m_median": float(np.median(err)),
        "tinyrenderer_depth_abs_err_m_p99": float(np.quantile(err, 0.99)),
    }
    print(json.dumps(res, indent=2))  # noqa: T201 - a benchmark prints
    return res


if __name__ == "__main__":
    main()
