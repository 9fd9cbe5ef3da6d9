"""Prototype: triangle-id rasterisation through OpenGL (moderngl, headless EGL, Mesa llvmpipe).

``python tools/raster_gl.py [--repeats N] [--samples N]`` measures what the
candidate renders of the paint labeller would cost if drawn by GL instead of cast by the
BVH, on the bench workload (``bench_manifest``, 224x224, K = 9): context creation, scene
upload, per view draw + readback of the scene ids (and depth), paint-mesh upload, per view
paint draw + readback, and the total per sample (capture view + 9 candidate views of scene
and paint), with the ray caster's figures (one thread) on the same views beside them. It
runs itself in subprocesses with ``LP_NUM_THREADS=0`` (no rasteriser thread), ``=1`` and
llvmpipe's default (one per core), prints a table (median ms over the repeats) and one
JSON line. ``--child`` runs one configuration in this process and prints its JSON; the
variable must be set before the EGL context is made, so per process, not per draw.

Conventions (the pitfalls):

- Our camera is OpenCV (x right, y down, z forward), pixel (u, v) centre at integers; GL
  samples pixel i at window coordinate i + 0.5 with y up. The projection below maps
  u -> x_w = u + 0.5 and v -> y_w = v + 0.5 *without* a y flip: glReadPixels returns the
  bottom window row (y_w = 0.5) first, which is then our row v = 0, so the array read
  back is already top-row-first. (The y mirror reverses the winding; nothing is culled.)
- Depth is reversed-Z with ``glClipControl(GL_LOWER_LEFT, GL_ZERO_TO_ONE)`` and a float32
  depth attachment (moderngl's depth textures are 24-bit fixed point; the storage is
  re-specified as GL_DEPTH_COMPONENT32F by hand): window depth = near / z, cleared to 0,
  test GREATER, far plane at infinity (the ray caster has none either). Ray distance
  t = near / depth / ray_z. Without clip control it falls back to a standard [-1, 1]
  projection with near/far (precision then falls off with 1 / z^2).
- Vertices are uploaded float32 *relative to the mesh's centre* (float64 kept on the
  CPU); the model-view-projection is composed in float64 per view.
- gl_PrimitiveID of an indexed GL_TRIANGLES draw is the triangle's index in the index
  buffer, so the id is that plus an offset uniform; the integer attachment is cleared
  to -1 with glClearBufferiv (moderngl's clear); triangles nearer than ``near`` are
  clipped by GL but hit by the ray caster.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

NEAR_M = 0.01
FAR_M = 100.0  # only for the fallback (no clip control) projection

GL_TEXTURE_2D = 0x0DE1
GL_DEPTH_COMPONENT = 0x1902
GL_DEPTH_COMPONENT32F = 0x8CAC
GL_FLOAT = 0x1406
GL_TEXTURE_INTERNAL_FORMAT = 0x1003
GL_LOWER_LEFT = 0x8CA1
GL_ZERO_TO_ONE = 0x935F

VERT = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); }
"""
FRAG = """
#version 330
uniform int offset;
layout(location = 0) out int id;
void main() { id = gl_PrimitiveID + offset; }
"""


class _GL:
    """The few raw GL entry points moderngl does not expose, through eglGetProcAddress."""

    def __init__(self) -> None:
        egl = ctypes.CDLL("libEGL.so.1")
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]

        def fn(name: str, *args):  # noqa: ANN202
            p = egl.eglGetProcAddress(name.encode())
            return ctypes.CFUNCTYPE(None, *args)(p) if p else None

        u, i, p = ctypes.c_uint, ctypes.c_int, ctypes.c_void_p
        self.clip_control = fn("glClipControl", u, u)
        self.bind_texture = fn("glBindTexture", u, u)
        self.tex_image_2d = fn("glTexImage2D", u, i, i, i, i, i, u, u, p)
        self.get_tex_level_parameteriv = fn(
            "glGetTexLevelParameteriv", u, i, u, ctypes.POINTER(ctypes.c_int)
        )


def projection(intr, reversed_z: bool) -> np.ndarray:  # noqa: ANN001
    """(4, 4) float64 OpenCV camera frame -> clip: pixel (u, v) at window (u + .5, v + .5)."""
    w, h = intr.width, intr.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.fx / w
    P[0, 2] = 2.0 * (intr.cx + 0.5) / w - 1.0
    P[1, 1] = 2.0 * intr.fy / h
    P[1, 2] = 2.0 * (intr.cy + 0.5) / h - 1.0
    P[3, 2] = 1.0
    if reversed_z:  # z_ndc = near / z in [0, 1] (GL_ZERO_TO_ONE), 1 at near, 0 at infinity
        P[2, 3] = NEAR_M
    else:  # standard: z_ndc = -1 at near, +1 at far
        P[2, 2] = (FAR_M + NEAR_M) / (FAR_M - NEAR_M)
        P[2, 3] = -2.0 * FAR_M * NEAR_M / (FAR_M - NEAR_M)
    return P


class GLMesh:
    """Triangles in GL buffers, float32 relative to ``centre`` (float64)."""

    def __init__(self, raster: GLRaster, capacity_v: int = 0, capacity_f: int = 0) -> None:
        self.raster = raster
        self.vbo = self.ibo = self.vao = None
        self.cap_v = self.cap_f = 0
        self.n_faces = 0
        self.centre = np.zeros(3)
        if capacity_v:
            self._alloc(capacity_v, capacity_f)

    def _alloc(self, nv: int, nf: int) -> None:
        ctx = self.raster.ctx
        for obj in (self.vao, self.vbo, self.ibo):
            if obj is not None:
                obj.release()
        self.vbo = ctx.buffer(reserve=nv * 12)
        self.ibo = ctx.buffer(reserve=nf * 12)
        self.vao = ctx.vertex_array(
            self.raster.prog,
            [(self.vbo, "3f", "in_pos")],
            index_buffer=self.ibo,
            index_element_size=4,
        )
        self.cap_v, self.cap_f = nv, nf

    def upload(self, vertices, faces) -> GLMesh:  # noqa: ANN001
        v = np.asarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        if len(v) > self.cap_v or len(f) > self.cap_f:
            self._alloc(max(len(v), int(1.25 * self.cap_v)), max(len(f), int(1.25 * self.cap_f)))
        self.centre = 0.5 * (v.min(axis=0) + v.max(axis=0)) if len(v) else np.zeros(3)
        self.vbo.write(np.ascontiguousarray(v - self.centre, dtype=np.float32))
        self.ibo.write(f)
        self.n_faces = len(f)
        return self


class GLRaster:
    """An EGL context, one program and ``n_targets`` offscreen id (R32I) + depth targets."""

    def __init__(self, intr, n_targets: int = 2) -> None:  # noqa: ANN001
        import moderngl

        self.intr = intr
        self.ctx = moderngl.create_context(standalone=True, backend="egl")
        self.gl = _GL()
        self.reversed_z = self.gl.clip_control is not None
        if self.reversed_z:
            self.gl.clip_control(GL_LOWER_LEFT, GL_ZERO_TO_ONE)
        self.P = projection(intr, self.reversed_z)
        self.prog = self.ctx.program(vertex_shader=VERT, fragment_shader=FRAG)
        size = (intr.width, intr.height)
        self.depth_format = None
        self.targets = []
        for _ in range(n_targets):
            ids = self.ctx.texture(size, 1, dtype="i4")
            depth = self.ctx.depth_texture(size)
            self.depth_format = self._depth_to_f32(depth, size)
            self.targets.append(self.ctx.framebuffer([ids], depth))
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        self.ctx.depth_func = ">" if self.reversed_z else "<"
        self.clear_depth = 0.0 if self.reversed_z else 1.0
        self.ids_out = [np.empty(intr.shape, np.int32) for _ in range(n_targets)]
        self.depth_out = [np.empty(intr.shape, np.float32) for _ in range(n_targets)]

    def _depth_to_f32(self, depth, size) -> int:  # noqa: ANN001
        """Re-specify a moderngl depth texture's storage as 32-bit float; its internal format."""
        gl = self.gl
        gl.bind_texture(GL_TEXTURE_2D, depth.glo)
        gl.tex_image_2d(
            GL_TEXTURE_2D,
            0,
            GL_DEPTH_COMPONENT32F,
            size[0],
            size[1],
            0,
            GL_DEPTH_COMPONENT,
            GL_FLOAT,
            None,
        )
        fmt = ctypes.c_int(0)
        gl.get_tex_level_parameteriv(
            GL_TEXTURE_2D, 0, GL_TEXTURE_INTERNAL_FORMAT, ctypes.byref(fmt)
        )
        gl.bind_texture(GL_TEXTURE_2D, 0)
        return fmt.value

    def mvp(self, pose, centre) -> np.ndarray:  # noqa: ANN001
        """float32 (column-major bytes) world-relative-to-centre -> clip, composed in float64."""
        mv = np.eye(4)
        mv[:3, :3] = pose.R.T
        mv[:3, 3] = pose.R.T @ (centre - pose.t)
        return (self.P @ mv).astype(np.float32).T.copy()

    def draw(self, mesh: GLMesh, pose, target: int = 0, offset: int = 0, depth: bool = True):  # noqa: ANN001, ANN201
        """(H, W) int32 triangle ids (-1: nothing) and (H, W) float32 window depth (or None),
        row 0 the top (v = 0); the arrays are reused by the next draw to ``target``."""
        fbo = self.targets[target]
        fbo.use()
        fbo.clear(red=-1, depth=self.clear_depth)
        self.prog["mvp"].write(self.mvp(pose, mesh.centre))
        self.prog["offset"].value = offset
        mesh.vao.render(vertices=3 * mesh.n_faces)
        ids = self.ids_out[target]
        fbo.read_into(ids, components=1, attachment=0, dtype="i4")
        if not depth:
            return ids, None
        d = self.depth_out[target]
        fbo.read_into(d, components=1, attachment=-1, dtype="f4")
        return ids, d

    def distance(self, depth, ray_z) -> np.ndarray:  # noqa: ANN001
        """Ray distance (inf where nothing was drawn) from window depth; ``ray_z`` the unit
        camera rays' z (H, W)."""
        d = depth.astype(np.float64)
        if self.reversed_z:
            z = np.where(d > 0, NEAR_M / np.maximum(d, 1e-30), np.inf)
        else:
            zn = 2.0 * d - 1.0
            z = np.where(
                d < 1, 2.0 * FAR_M * NEAR_M / (FAR_M + NEAR_M - zn * (FAR_M - NEAR_M)), np.inf
            )
        return z / ray_z


def ray_triangle_t(orig, dirs, tri) -> np.ndarray:  # noqa: ANN001
    """float64 Möller-Trumbore distance of rays ``orig`` (3,) + t ``dirs`` (N, 3) to
    triangles ``tri`` (N, 3, 3); nan where the ray misses the triangle's interior."""
    o = np.asarray(orig, np.float64)
    d = np.asarray(dirs, np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    inv = 1.0 / np.where(det == 0, np.nan, det)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    eps = 1e-7
    ok = (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 0)
    return np.where(ok, t, np.nan)


def _med(xs: list[float]) -> float:
    return float(statistics.median(xs)) * 1e3


def workload(out: Path, n_samples: int):  # noqa: ANN201
    """The bench workload's first shard: renderer (1 thread), intrinsics, capture, cfg."""
    from datafactory.benchmarks.bench import bench_manifest
    from datafactory.pipeline import renderer_for
    from datafactory.run import plan_run
    from datafactory.seeding import Stage, rng_for
    from datafactory.stages.capture import capture
    from datafactory.stages.poses import sample_poses

    man = bench_manifest()
    plan = replace(plan_run(man, out), render_threads=1)
    intr = plan.intrinsics
    r = renderer_for(plan, plan.scene_for_shard(0))
    draws = sample_poses(
        r, r.scene.bounds, man.poses, n_samples, rng_for(man.run.seed, Stage.POSES, 0)
    )
    cap = capture(r, intr, draws.poses)
    return man, intr, r, cap


def run_child(out: Path, repeats: int, n_samples: int) -> dict:
    from datafactory.camera import Pose, pixel_rays
    from datafactory.stages.candidates import candidate_pixels, candidate_poses
    from datafactory.stages.paint import paint

    man, intr, r, cap = workload(out, n_samples)
    cfg = man.labels
    scene = r.scene
    rays_cam = pixel_rays(intr)
    dirs_cam = rays_cam.reshape(-1, 3)
    pixels = candidate_pixels(intr, *cfg.grid)
    paints = [
        paint(cap.depth_m[i], intr, Pose(cap.pose[i]), cfg) for i in range(n_samples)
    ]

    times: dict[str, list[float]] = {
        k: []
        for k in (
            "context",
            "scene_upload",
            "scene_view_ids",
            "scene_view_ids_depth",
            "paint_upload",
            "paint_view_ids",
            "paint_view_ids_depth",
            "sample_total",
            "raycast_view",
            "raycast_overlay_build",
            "raycast_paint_view",
        )
    }
    raster = None
    for _rep in range(repeats):
        t0 = time.perf_counter()
        if raster is not None:
            raster.ctx.release()
        raster = GLRaster(intr)
        times["context"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        smesh = GLMesh(raster).upload(scene.vertices, scene.faces)
        raster.ctx.finish()
        times["scene_upload"].append(time.perf_counter() - t0)
        pmesh = GLMesh(raster)
        raster.draw(smesh, Pose(cap.pose[0]))  # warm up (shader JIT)
        sv, svd, pu, pv, pvd, tot = [], [], [], [], [], []
        for i in range(n_samples):
            pose = Pose(cap.pose[i])
            cposes = [Pose(T) for T in candidate_poses(pose, intr, pixels, cfg.step_m)]
            ts = time.perf_counter()
            t0 = ts
            raster.draw(smesh, pose, 0, depth=True)
            svd.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            pmesh.upload(paints[i].vertices, paints[i].faces)
            raster.ctx.finish()
            pu.append(time.perf_counter() - t0)
            for cp in cposes:
                t0 = time.perf_counter()
                raster.draw(smesh, cp, 0, depth=True)
                t1 = time.perf_counter()
                raster.draw(pmesh, cp, 1, depth=True)
                t2 = time.perf_counter()
                svd.append(t1 - t0)
                pvd.append(t2 - t1)
            tot.append(time.perf_counter() - ts)
            for cp in cposes[:3]:  # ids only, no depth readback
                t0 = time.perf_counter()
                raster.draw(smesh, cp, 0, depth=False)
                t1 = time.perf_counter()
                raster.draw(pmesh, cp, 1, depth=False)
                t2 = time.perf_counter()
                sv.append(t1 - t0)
                pv.append(t2 - t1)
        for k, xs in (
            ("scene_view_ids", sv),
            ("scene_view_ids_depth", svd),
            ("paint_upload", pu),
            ("paint_view_ids", pv),
            ("paint_view_ids_depth", pvd),
            ("sample_total", tot),
        ):
            times[k].append(statistics.median(xs))
        # the ray caster on the same views, one thread: scene hits, paint BVH, paint t
        pose = Pose(cap.pose[0])
        cp = Pose(candidate_poses(pose, intr, pixels, cfg.step_m)[0])
        t0 = time.perf_counter()
        r.cast(cp.t, dirs_cam @ cp.R.T)
        times["raycast_view"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ov = r.make_overlay(paints[0].vertices, paints[0].faces)
        ov.cast_t(np.zeros(3), np.array([[0.0, 0.0, 1.0]]))  # the BVH is built on first use
        times["raycast_overlay_build"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ov.cast_t(cp.t, dirs_cam @ cp.R.T)
        times["raycast_paint_view"].append(time.perf_counter() - t0)

    res = {
        "ms": {k: _med(v) for k, v in times.items()},
        "repeats": repeats,
        "samples": n_samples,
        "scene_triangles": len(scene.faces),
        "paint_triangles_median": int(np.median([len(p.faces) for p in paints])),
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", "default"),
        "gl_renderer": raster.ctx.info["GL_RENDERER"],
        "reversed_z": raster.reversed_z,
        "depth_internal_format": hex(raster.depth_format or 0),
        "step_m": cfg.step_m,
        "check": check(raster, smesh, r, intr, cap, rays_cam, n_samples),
    }
    raster.ctx.release()
    return res


def check(raster: GLRaster, smesh: GLMesh, r, intr, cap, rays_cam, n: int) -> dict:  # noqa: ANN001
    """GL ids against the ray caster's on the capture views."""
    from datafactory.camera import Pose

    scene = r.scene
    ray_z = rays_cam[..., 2]
    agree, tie, sil, other, rel_t_cast, rel_t_gl, npx = 0, 0, 0, 0, [], [], 0
    for i in range(n):
        pose = Pose(cap.pose[i])
        dirs = rays_cam.reshape(-1, 3) @ pose.R.T
        hits = r.cast(pose.t, dirs)
        ids, depth = raster.draw(smesh, pose, 0, depth=True)
        ids = ids.reshape(-1).astype(np.int64)
        t_gl = raster.distance(depth, ray_z).reshape(-1)
        same = ids == hits.prim
        both = same & (ids >= 0)
        agree += int(same.sum())
        npx += ids.size
        o32 = np.asarray(pose.t, np.float32).astype(np.float64)
        d32 = np.asarray(dirs, np.float32).astype(np.float64)
        tri = scene.vertices[scene.faces[ids[both]]]
        t_ex = ray_triangle_t(o32, d32[both], tri)
        ok = np.isfinite(t_ex)
        rel_t_cast.append(np.abs(hits.t_m[both][ok] - t_ex[ok]) / t_ex[ok])
        rel_t_gl.append(np.abs(t_gl[both][ok] - t_ex[ok]) / t_ex[ok])
        diff = ~same
        one_miss = diff & ((ids < 0) | (hits.prim < 0))
        sil += int(one_miss.sum())
        # both hit, different triangles: the same surface (a shared edge, within GL's
        # sub-pixel vertex snapping, or coplanar faces) when the GL depth gives the caster's t
        dh = diff & ~one_miss
        tc = hits.t_m[dh].astype(np.float64)
        near = np.abs(t_gl[dh] - tc) <= 1e-4 * tc + 1e-5
        tie += int(near.sum())
        other += int((~near).sum())
    rc = np.concatenate(rel_t_cast)
    rg = np.concatenate(rel_t_gl)
    return {
        "views": n,
        "pixels": npx,
        "id_agreement": agree / npx,
        "differ_edge_tie": tie / npx,
        "differ_hit_vs_miss": sil / npx,
        "differ_other": other / npx,
        "raycast_t_rel_err_max": float(rc.max()) if rc.size else None,
        "raycast_t_rel_err_median": float(np.median(rc)) if rc.size else None,
        "gl_depth_t_rel_err_max": float(rg.max()) if rg.size else None,
        "gl_depth_t_rel_err_median": float(np.median(rg)) if rg.size else None,
    }


CONFIGS = (("LP_NUM_THREADS=0", "0"), ("LP_NUM_THREADS=1", "1"), ("llvmpipe default", None))
"""0: no rasteriser threads, all in the calling thread; 1: one rasteriser thread besides the
calling one (vertex work, setup and binning stay there); default: one per core."""

ROWS = (
    ("context", "context creation"),
    ("scene_upload", "scene upload"),
    ("scene_view_ids", "scene view: draw + ids"),
    ("scene_view_ids_depth", "scene view: draw + ids + depth"),
    ("paint_upload", "paint mesh upload"),
    ("paint_view_ids", "paint view: draw + ids"),
    ("paint_view_ids_depth", "paint view: draw + ids + depth"),
    ("sample_total", "sample: capture + 9 x (scene + paint)"),
    ("raycast_view", "ray caster (1 thr): scene view, hits"),
    ("raycast_overlay_build", "ray caster (1 thr): paint BVH build"),
    ("raycast_paint_view", "ray caster (1 thr): paint view, t"),
)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--child", action="store_true", help="one configuration, JSON out")
    ap.add_argument("--out", type=Path, default=None, help="work folder (scenes)")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(run_child(args.out, args.repeats, args.samples)))  # noqa: T201
        return
    with tempfile.TemporaryDirectory(prefix="datafactory-raster-gl-") as tmp:
        out = args.out or Path(tmp) / "run"
        workload(out, 1)  # build the scenes once, outside the children's clocks
        results = {}
        for label, lp in CONFIGS:
            env = dict(os.environ)
            env.pop("LP_NUM_THREADS", None)
            if lp is not None:
                env["LP_NUM_THREADS"] = lp
            cmd = [sys.executable, str(Path(__file__).resolve()), "--child"]
            cmd += ["--out", str(out), "--repeats", str(args.repeats)]
            cmd += ["--samples", str(args.samples)]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            results[label] = json.loads(p.stdout.strip().splitlines()[-1])
    labels = list(results)
    first = results[labels[0]]
    lines: list[str] = []
    lines.append(
        f"{first['gl_renderer']}; scene {first['scene_triangles']} triangles, paint "
        f"~{first['paint_triangles_median']} triangles; medians of {args.repeats} repeats "
        f"x {args.samples} samples, ms"
    )
    lines.append(f"{'':40s}" + "".join(f"{lab:>20s}" for lab in labels))
    for key, name in ROWS:
        lines.append(f"{name:40s}" + "".join(f"{results[lab]['ms'][key]:20.2f}" for lab in labels))
    c = first["check"]
    lines.append(
        f"capture views: ids agree {100 * c['id_agreement']:.3f}% (edge ties "
        f"{100 * c['differ_edge_tie']:.3f}%, hit/miss {100 * c['differ_hit_vs_miss']:.3f}%, "
        f"other {100 * c['differ_other']:.3f}%); t rel err max: ray caster "
        f"{c['raycast_t_rel_err_max']:.2e}, GL depth {c['gl_depth_t_rel_err_max']:.2e}"
    )
    lines.append(json.dumps(results))
    print("\n".join(lines))  # noqa: T201 - a benchmark prints


if __name__ == "__main__":
    main()
