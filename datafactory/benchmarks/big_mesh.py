"""Big imported meshes: what a scan of millions of triangles costs to import, store, load,
build a BVH for and render (``python -m datafactory.benchmarks.big_mesh [TRIANGLES]``).

The mesh is synthetic and scan-like: a closed 8 x 6 x 3 m room whose six walls are finely
triangulated grids with a little noise, and a colour per vertex (as Replica or ScanNet
PLYs have), written as a binary PLY. Every step's wall time and the process's resident
memory after it (and its peak) are printed as JSON; BENCHMARKS.md ("Big meshes") records them.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def _rss_mib() -> tuple[float, float]:
    """(current, peak) resident memory of this process, MiB."""
    cur = peak = 0.0
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                cur = int(line.split()[1]) / 1024.0
            elif line.startswith("VmHWM:"):
                peak = int(line.split()[1]) / 1024.0
    return cur, peak


def scan_like_room(triangles: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """About ``triangles`` triangles of a closed box room (normals inwards), vertex colours.

    Returns (V, 3) float64 metres, (F, 3) int64, (V, 3) uint8."""
    rng = np.random.default_rng(seed)
    size = np.array([8.0, 6.0, 3.0])
    areas = np.array([size[1] * size[2]] * 2 + [size[0] * size[2]] * 2 + [size[0] * size[1]] * 2)
    verts, faces, off = [], [], 0
    for k, area in enumerate(areas):
        axis, side = k // 2, k % 2
        a, b = [i for i in range(3) if i != axis]
        n_tri = triangles * area / areas.sum()
        na = max(2, int(np.sqrt(n_tri / 2 * size[a] / size[b])) + 1)
        nb = max(2, int(n_tri / 2 / (na - 1)) + 1)
        ga, gb = np.meshgrid(
            np.linspace(0, size[a], na), np.linspace(0, size[b], nb), indexing="ij"
        )
        v = np.zeros((na * nb, 3))
        v[:, a], v[:, b] = ga.ravel(), gb.ravel()
        v[:, axis] = side * size[axis] + rng.normal(0, 0.002, na * nb)
        i = np.arange(na * nb).reshape(na, nb)
        q = np.stack([i[:-1, :-1], i[1:, :-1], i[1:, 1:], i[:-1, 1:]], -1).reshape(-1, 4)
        f = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
        inward = np.zeros(3)
        inward[axis] = 1.0 if side == 0 else -1.0
        p = v[f]
        if np.cross(p[0, 1] - p[0, 0], p[0, 2] - p[0, 0]) @ inward < 0:
            f = f[:, ::-1]
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    v = np.concatenate(verts)
    colours = np.clip(rng.normal([120, 140, 160], 25, (len(v), 3)), 0, 255).astype(np.uint8)
    return v, np.concatenate(faces), colours


_WORKER = """
import json, sys, time
import numpy as np
from datafactory.benchmarks.big_mesh import _rss_mib
from datafactory.camera import Intrinsics, Pose
from datafactory.manifest import PosesSection
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.imported import load_mesh_file
from datafactory.scenes.mesh import SceneMesh
from datafactory.stages.poses import sample_poses

what, src, dst = sys.argv[1:4]
base = _rss_mib()[0]
out = {"rss_base_mib": round(base, 1)}
t0 = time.perf_counter()
if what == "import":  # what the driver does: import the file, write OUT/scenes/
    scene = load_mesh_file(src, max_triangles=100_000_000)
    out["import_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene.save(dst)
    out["save_npz_s"] = time.perf_counter() - t0
    out["triangles"] = int(len(scene.faces))
    out["scene_mib"] = scene.nbytes / 2**20
else:  # what a worker does: load the scene, build the BVH, render, draw poses
    scene = SceneMesh.load(dst)
    out["load_npz_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = RaycastRenderer(scene, threads=0)
    intr = Intrinsics.from_fov(224, 224, 90.0)
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # looking along +x
    T[:3, 3] = (1.0, 3.0, 1.5)
    r.render(intr, Pose(T))  # open3d builds the BVH on the first query
    out["build_bvh_and_first_render_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(5):
        r.render(intr, Pose(T))
    out["render_224_s"] = (time.perf_counter() - t0) / 5
    t0 = time.perf_counter()
    sample_poses(r, scene.bounds, PosesSection(), 16, np.random.default_rng(0))
    out["sample_16_poses_s"] = time.perf_counter() - t0
    out["renderer_nbytes_mib"] = r.nbytes / 2**20
cur, peak = _rss_mib()
out["rss_held_mib"] = cur - base
out["rss_peak_mib"] = peak - base
print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
"""


def run(triangles: int = 2_000_000) -> dict:
    """Import and store a scan-like mesh of ``triangles`` (one process, as the driver
    does), then load it, build its BVH, render and draw poses (a second process, as a
    worker does). Timings (s) and memory (MiB, above each process's baseline after its
    imports) as a dict."""
    import subprocess

    import trimesh

    out: dict = {"triangles_asked": triangles}
    with tempfile.TemporaryDirectory(prefix="datafactory-big-") as tmp:
        ply, npz = Path(tmp) / "scan.ply", Path(tmp) / "scene.npz"
        v, f, c = scan_like_room(triangles)
        trimesh.Trimesh(v, f, vertex_colors=c, process=False).export(ply)
        out["ply_mib"] = round(ply.stat().st_size / 2**20, 1)
        for what in ("import", "worker"):
            res = subprocess.run(
                [sys.executable, "-c", _WORKER, what, str(ply), str(npz)],
                check=True,
                capture_output=True,
                text=True,
            )
            out[what] = json.loads(res.stdout.strip().splitlines()[-1])
        out["npz_mib"] = round(npz.stat().st_size / 2**20, 1)
    return out


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2_000_000
    print(json.dumps(run(n), indent=1))  # noqa: T201 - a benchmark's output
