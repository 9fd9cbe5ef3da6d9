"""`datafactory report DIR`: one self-contained HTML page to look at a run.

``DIR/report/index.html``, every image embedded as a base64 PNG drawn with matplotlib
(:mod:`datafactory.reporting.charts`): the arrays a shard holds (from
:data:`datafactory.io.schema.ARRAYS`), a sample of every scene like the paper's Figure 1
(RGB with the Goto and Lookat pixels, depth with its colour bar, the painted view from the
best candidate, the candidates with their unseen counts), the Goto and Lookat heat maps
with the non-exposing samples kept apart, the unseen fractions and a ΔE histogram on a log
axis, per-shard timings, a plan of each scene (its walls cut at the cameras' height, the
camera positions, a scale bar) and the audits' tables (when ``DIR/audit/*.json`` exist).
"""

from __future__ import annotations

import html
import json

import numpy as np
import trimesh
import zarr
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.patheffects import withStroke

from datafactory.camera import Pose
from datafactory.io.location import Location, as_location, write_bytes_atomic
from datafactory.io.schema import ARRAYS, CAMERA_FRAME, IMAGE_FRAME, WORLD_FRAME, ArraySpec
from datafactory.pipeline import FinishedRun
from datafactory.render.base import PAINT_RGB, Renderer
from datafactory.reporting import charts
from datafactory.reporting.html import figure, html_page, img, table
from datafactory.stages.candidates import candidate_poses
from datafactory.stages.count import delta_e
from datafactory.stages.paint import paint

MOSAIC_SAMPLES = 4
"""Samples shown at least (one of each scene first, then spread over the run)."""
MOSAIC_SCENES = 8
"""Scenes with a sample shown at most (spread over a bigger scene set)."""
DELTA_E_SAMPLES = 2
"""Samples whose candidates' views give the ΔE histogram."""
PAINT = "#ff0000"
CROSS = withStroke(linewidth=4, foreground="black")


def _f(x: float | None, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def pick_samples(
    scene_ids: np.ndarray, least: int = MOSAIC_SAMPLES, most_scenes: int = MOSAIC_SCENES
) -> list[int]:
    """Sample indices to show: the first sample of each scene (of at most ``most_scenes``
    scenes, spread evenly over them), then evenly spaced others up to ``least``."""
    ids = np.asarray(scene_ids).astype(np.int64).ravel()
    if not len(ids):
        return []
    scenes, first = np.unique(ids, return_index=True)
    keep = np.unique(np.linspace(0, len(scenes) - 1, min(most_scenes, len(scenes))).round())
    picks = {int(first[int(k)]) for k in keep}
    target = min(max(least, len(picks)), len(ids))
    spread = np.linspace(0, len(ids) - 1, max(least, 1)).round().astype(int)
    for i in [*spread.tolist(), *range(len(ids))]:
        if len(picks) >= target:
            break
        picks.add(int(i))
    return sorted(picks)


# -- the arrays -----------------------------------------------------------------------------
def _frame_short(sp: ArraySpec) -> str:
    if sp.frame is None:
        return ""
    return sp.frame.split(";")[0].split(":")[0]


def arrays_table(ctx: FinishedRun) -> str:
    """The arrays of this run's shards, from the schema, with their shapes here."""
    g = ctx.ds.shards[0]
    names = set(g.array_keys())
    n = len(ctx.ds)
    rows = []
    for sp in ARRAYS:
        if sp.name not in names:
            continue
        arr = g[sp.name]
        assert isinstance(arr, zarr.Array)
        shape = tuple(arr.shape)
        here = (n, *shape[1:]) if sp.per_sample else shape
        rows.append(
            [
                f"<code>{html.escape(sp.name)}</code>",
                html.escape(sp.shape_text()),
                html.escape(str(here)),
                html.escape(sp.dtype),
                html.escape(sp.units or ""),
                html.escape(_frame_short(sp)),
                f"<b>{html.escape(sp.long_name)}</b>: {html.escape(sp.description)}",
            ]
        )
    frames = "".join(
        f"<li>{html.escape(f)}</li>"
        for f in (IMAGE_FRAME, CAMERA_FRAME, WORLD_FRAME, "T_world_cam: camera to world")
    )
    return (
        "<h2>Arrays</h2><p>Every shard holds these arrays (N samples, H x W pixels, K "
        "candidates; <i>shape here</i> counts the whole run). Units in UDUNITS spelling, as "
        "each array's <code>units</code> attribute.</p>"
        + table(
            rows,
            ["array", "shape", "shape here", "dtype", "units", "frame", "what a value means"],
            raw=True,
            cls="text",
        )
        + f"<p>Frames:</p><ul>{frames}</ul>"
    )


# -- the samples ----------------------------------------------------------------------------
def _mark(ax: Axes, p: np.ndarray, colour: str, label: str, size: float = 16) -> None:
    if np.all(np.isfinite(p)):
        ax.plot(
            [float(p[0])],
            [float(p[1])],
            marker="+",
            markersize=size,
            markeredgewidth=2.5,
            color=colour,
            linestyle="none",
            path_effects=[CROSS],
            label=label,
        )


def mosaic(
    i: int,
    where: str,
    s: dict[str, np.ndarray],
    painted_rgb: np.ndarray,
    best: int | None,
    pixels: np.ndarray,
    counted: str = "pixels",
) -> bytes:
    """Sample ``i`` as four panels (RGB with Goto and Lookat, depth, the painted view from
    candidate ``best`` (None: from the capture pose), the candidates' unseen counts) with
    one legend."""
    rgb, depth = s["rgb"], s["depth"]
    counts, valid = np.asarray(s["unseen_count"]), np.asarray(s["candidate_valid"], bool)
    ne = bool(s["non_exposing"])
    with charts.style():
        fig, axes = charts.new_figure(11.6, 3.2, ncols=4)
        a0, a1, a2, a3 = axes[0]
        a0.imshow(rgb)
        _mark(a0, s["goto"], charts.GOTO, "Goto pixel")
        _mark(a0, s["lookat"], charts.LOOKAT, "Lookat pixel")
        charts.image_axes(a0, "RGB, Goto and Lookat")
        charts.depth_image(fig, a1, depth, "depth")
        a2.imshow(painted_rgb)
        charts.image_axes(
            a2, "painted, from the capture" if best is None else f"painted, from candidate {best}"
        )
        a3.imshow((np.asarray(rgb, np.float32) * 0.5).astype(np.uint8))
        top = max(int(counts.max()), 1)
        sc = a3.scatter(
            pixels[valid, 0],
            pixels[valid, 1],
            s=20 + 280 * np.sqrt(counts[valid] / top),
            c=counts[valid],
            cmap="plasma",
            vmin=0,
            vmax=top,
            edgecolors="white",
            linewidths=0.8,
        )
        for (x, y), n in zip(pixels[valid], counts[valid], strict=True):
            a3.annotate(
                str(int(n)),
                (float(x), float(y)),
                xytext=(0, 9),
                textcoords="offset points",
                ha="center",
                color="white",
                fontsize=7,
            )
        if (~valid).any():
            a3.scatter(
                pixels[~valid, 0],
                pixels[~valid, 1],
                marker="x",
                s=36,
                color="#bbbbbb",
                linewidths=1.5,
                label="invalid move",
            )
        a3.set_xlim(-0.5, rgb.shape[1] - 0.5)
        a3.set_ylim(rgb.shape[0] - 0.5, -0.5)
        charts.image_axes(a3, f"candidates: unseen {counted}")
        fig.colorbar(sc, ax=a3, shrink=0.85, label=f"unseen {counted}")
        handles = [
            Line2D(
                [],
                [],
                marker="+",
                markersize=11,
                markeredgewidth=2.5,
                color=charts.GOTO,
                linestyle="none",
                label="Goto pixel",
            ),
            Line2D(
                [],
                [],
                marker="+",
                markersize=11,
                markeredgewidth=2.5,
                color=charts.LOOKAT,
                linestyle="none",
                label="Lookat pixel",
            ),
            Patch(color=PAINT, label="paint: surface seen from the capture"),
            Line2D(
                [],
                [],
                marker="o",
                color="#f0f921",
                markeredgecolor="white",
                linestyle="none",
                label=f"valid candidate (size, colour: unseen {counted})",
            ),
            Line2D([], [], marker="x", color="#bbbbbb", linestyle="none", label="invalid move"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncols=5, frameon=False)
        ne_text = ": non-exposing, Goto and Lookat at the deepest pixel" if ne else ""
        fig.suptitle(f"sample {i} ({where}){ne_text}", fontsize=10)
        return charts.png_bytes(fig)


def _samples(ctx: FinishedRun, picks: list[int], pixels: np.ndarray) -> tuple[str, list]:
    intr, man = ctx.intr, ctx.man
    offsets = np.cumsum([int(s["samples"]) for s in ctx.ds.index["shards"]])
    parts, cand_frames = [], []
    for n, i in enumerate(picks):
        s = ctx.ds[i]
        depth, pose = s["depth"], Pose(s["pose"])
        counts, valid = s["unseen_count"], s["candidate_valid"]
        sid = int(s["scene_id"])
        renderer = ctx.renderer(sid)
        pm = paint(depth, intr, pose, man.labels)
        overlay = renderer.make_overlay(pm.vertices, pm.faces)
        poses = candidate_poses(pose, intr, pixels, man.labels.step_m)
        best = int(np.argmax(counts))
        shown = best if counts[best] > 0 else None
        view_pose = pose if shown is None else Pose(poses[best])
        painted = renderer.render(intr, view_pose, overlay)
        if n < DELTA_E_SAMPLES:
            for k in np.flatnonzero(valid):
                f = painted if k == best else renderer.render(intr, Pose(poses[k]), overlay)
                cand_frames.append(f.rgb[f.depth_m > 0])
        shard = int(np.searchsorted(offsets, i, side="right"))
        where = f"scene {sid}, shard {shard}"
        parts.append(
            f"<div>{img(mosaic(i, where, s, painted.rgb, shown, pixels, man.labels.counted), f'sample {i}, {where}')}</div>"
        )
    return "".join(parts), cand_frames


def label_charts(
    ctx: FinishedRun, arrays: dict[str, np.ndarray], frac: np.ndarray, de: np.ndarray
) -> list[bytes]:
    """The Goto and Lookat heat maps (non-exposing samples apart) and the two histograms."""
    intr, lab = ctx.intr, ctx.man.labels
    ne = np.asarray(arrays["non_exposing"], bool)
    out = []
    with charts.style():
        fig, axes = charts.new_figure(11.6, 4.3, ncols=2)
        for ax, name, title in zip(axes[0], ("goto", "lookat"), ("Goto", "Lookat"), strict=True):
            pts = np.asarray(arrays[name])
            charts.heatmap(
                fig,
                ax,
                pts[~ne],
                intr.width,
                intr.height,
                f"{title} pixels of the {int((~ne).sum())} exposing samples",
                apart=pts[ne],
                apart_label=f"non-exposing samples ({int(ne.sum())}): the deepest pixel",
            )
        out.append(charts.png_bytes(fig))
        fig, axes = charts.new_figure(11.6, 3.6, ncols=2)
        a, b = axes[0]
        charts.histogram(
            a,
            frac,
            25,
            (0.0, max(0.05, float(frac.max()) if frac.size else 0.05)),
            "unseen pixels / image pixels",
            "valid candidates",
            "Unseen fraction per valid candidate",
            vline=lab.non_exposing_fraction,
            vline_label=f"non-exposing below {lab.non_exposing_fraction:g} (all candidates)",
        )
        charts.histogram(
            b,
            de,
            30,
            (0.0, 150.0),
            "ΔE (CIE76) from the paint colour",
            "pixels",
            f"Colour of the candidates' views ({DELTA_E_SAMPLES} samples)",
            vline=lab.delta_e_threshold,
            vline_label=f"ΔE threshold {lab.delta_e_threshold:g}: below counts as painted",
            log=True,
        )
        out.append(charts.png_bytes(fig))
    return out


# -- the audits -----------------------------------------------------------------------------
def _audit_sections(root: Location) -> str:
    parts = []
    dpath, vpath = root / "audit" / "density.json", root / "audit" / "visibility.json"
    if dpath.is_file():
        d = json.loads(dpath.read_text())
        rows = (
            [
                [
                    name.capitalize() + " pixel",
                    f"{_f(d.get(name, {}).get('mean'))} ± {_f(d.get(name, {}).get('std'))}",
                    f"{d['paper'][name]['mean']} ± {d['paper'][name]['std']}",
                ]
                for name in ("goto", "lookat")
            ]
            if "paper" in d
            else []
        )
        ne = d.get("non_exposing", {})
        parts.append(
            f"<h2>Density audit (dense k={d.get('dense_k')} vs sparse k=3)</h2>"
            + table(rows, ["", "this run (screen diagonals)", "paper"])
            + f"<p>{d.get('samples_in_table', 0)} of {d.get('samples', 0)} samples in the table; "
            f"non-exposing: sparse {ne.get('sparse', 0)}, dense {ne.get('dense', 0)} (left out).</p>"
        )
    if vpath.is_file():
        v = json.loads(vpath.read_text())
        rows = [
            [k, _f(v[k]["median"]), _f(v[k]["mean"]), _f(v[k]["max"])]
            for k in ("iou", "precision", "recall")
        ]
        rows += [
            [k, _f(v[k]["median"], ".2f"), _f(v[k]["mean"], ".2f"), _f(v[k]["max"], ".2f")]
            for k in ("goto_error_px", "lookat_error_px")
        ]
        dis = [
            [c, x["paint_only"], x["geometric_only"], f"{100 * x['share']:.1f}%"]
            for c, x in v["disagreement"].items()
        ]
        verdict = "meets" if v.get("iou_median_ok") else "does not meet"
        parts.append(
            "<h2>Visibility audit (paint vs exact)</h2>"
            + table(rows, ["per sample", "median", "mean", "max"])
            + f"<p>Median IoU {verdict} the required {v.get('iou_required_median')}; "
            f"{v['samples']} samples, {v['candidates']} candidates.</p>"
            + "<h3>Where they disagree</h3>"
            + table(dis, ["category", "paint only", "geometric only", "share"])
            + "<p>"
            + "; ".join(
                f"<b>{html.escape(k)}</b>: {html.escape(t)}"
                for k, t in v.get("categories", {}).items()
            )
            + "</p>"
        )
    return (
        "".join(parts)
        or "<p>No audits yet (<code>datafactory audit density|visibility DIR</code>).</p>"
    )


# -- the page -------------------------------------------------------------------------------
def write_report(root: Location | str) -> Location:
    """Write ``DIR/report/index.html`` for a finished run; returns its path."""
    root = as_location(root)
    ctx = FinishedRun(root)
    intr, man = ctx.intr, ctx.man
    names = set(ctx.ds.shards[0].array_keys())
    has_labels = "goto" in names
    labels_text = (
        f"{html.escape(man.labels.method)}, counting unseen {man.labels.counted}"
        if has_labels
        else "none"
    )
    name = ctx.ds.index.get("name", root.name)
    body = [
        f"<h1>{html.escape(name)}</h1>",
        f"<p>{len(ctx.ds)} samples in {len(ctx.ds.index['shards'])} shards of "
        f"{len(ctx.ds.index['scenes'])} scenes, {intr.width}x{intr.height} px, "
        f"labels: {labels_text}, rendered by "
        f"<code>{html.escape(man.render.backend)}</code>; manifest "
        f"<code>{ctx.ds.index.get('manifest_hash', '')[:12]}</code>, code "
        f"<code>{html.escape(str(ctx.ds.index.get('code_version', '')))}</code>.</p>",
    ]
    if man.poses.file is not None:
        body.append(
            f"<p>Poses read from the poses file <code>{html.escape(man.poses.file)}</code> "
            f"(sha256 <code>{html.escape(str(man.poses.file_sha256 or '?')[:12])}</code>), "
            "not drawn: each shard labels the states its file gives (e.g. where a pilot "
            "flew, <code>datafactory poses</code>).</p>"
        )
    body.append(arrays_table(ctx))
    scene_ids = ctx.ds.array("scene_id")
    poses = ctx.ds.array("pose")
    if has_labels:
        arrays = {
            k: ctx.ds.array(k)
            for k in ("goto", "lookat", "unseen_count", "candidate_valid", "non_exposing")
        }
        # the non-exposing test's own count: the unseen pixels, stored apart when N counts voxels
        exposure = ctx.ds.array("unseen_pixels") if "unseen_pixels" in names else None
        pixels = ctx.ds.shard_array("candidate_pixels")
        picks = pick_samples(scene_ids)
        mosaics, frames = _samples(ctx, picks, pixels)
        shown = sorted({int(scene_ids[i]) for i in picks})
        body += [
            "<h2>Samples</h2>",
            f"<p>{len(picks)} samples, from scene{'s' if len(shown) > 1 else ''} "
            f"{', '.join(map(str, shown))} of {len(np.unique(scene_ids))}.</p>",
            mosaics,
        ]
        ne_rate = float(arrays["non_exposing"].mean())
        unseen = arrays["unseen_count"] if exposure is None else exposure
        frac = unseen[arrays["candidate_valid"]] / float(intr.width * intr.height)
        de = (
            delta_e(np.concatenate(frames).reshape(-1, 1, 3), PAINT_RGB).ravel()
            if frames
            else np.zeros(0)
        )
        body += [
            "<h2>Labels</h2>",
            f"<p>Non-exposing rate: <b>{100 * ne_rate:.1f}%</b> "
            f"({int(arrays['non_exposing'].sum())} of {len(arrays['non_exposing'])}); valid candidates "
            f"{100 * float(arrays['candidate_valid'].mean()):.1f}%; unseen fraction N / (H W) "
            f"median {_f(float(np.median(frac)) if frac.size else None)} (unseen pixels; the "
            f"Goto weights count unseen {man.labels.counted}).</p>",
            '<div class="charts">'
            + "".join(img(c, "label chart") for c in label_charts(ctx, arrays, frac, de))
            + "</div>",
        ]
    rows = []
    for s in ctx.ds.index["shards"]:
        rec = json.loads((root / s["manifest"]).read_text())
        t = rec.get("timings", {})
        rows.append(
            [
                s["shard_id"],
                rec.get("samples"),
                rec.get("scene_id"),
                *(
                    f"{t[k]:.2f}" if k in t else ""
                    for k in ("scene_load_s", "poses_s", "capture_s", "label_s", "compute_s")
                ),
            ]
        )
    body += [
        "<h2>Shards</h2>",
        table(
            rows,
            [
                "shard",
                "samples",
                "scene",
                "scene load s",
                "poses s",
                "capture s",
                "label s",
                "compute s",
            ],
        ),
    ]
    body += [scene_plans(ctx, scene_ids, poses)]
    body += [_audit_sections(root)]
    page = html_page(body, "datafactory report", title=f"datafactory report: {name}")
    out = root / "report"
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    write_bytes_atomic(path, page.encode())
    return path


# -- the scenes -----------------------------------------------------------------------------
THUMB_SCENES = 12
"""Scenes shown as plans (the first ones of a big scene set)."""
THUMB_PX = 220
"""Rays across the longer side of a plan."""
THUMB_CUT = 0.6
"""The shaded plan is cut at this fraction of the scene's height (below ceilings, above
furniture)."""


def plan_image(r: Renderer, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 RGB: the scene seen from straight above, cut at :data:`THUMB_CUT`
    of its height, shaded by its renderer (textures and all); white where nothing is hit.
    Row 0 is the +y (north) edge."""
    ext = np.maximum(hi[:2] - lo[:2], 1e-6)
    w = THUMB_PX if ext[0] >= ext[1] else max(8, int(THUMB_PX * ext[0] / ext[1]))
    h = THUMB_PX if ext[1] > ext[0] else max(8, int(THUMB_PX * ext[1] / ext[0]))
    xs = lo[0] + (np.arange(w) + 0.5) / w * ext[0]
    ys = hi[1] - (np.arange(h) + 0.5) / h * ext[1]
    gx, gy = np.meshgrid(xs, ys)
    z = lo[2] + THUMB_CUT * (hi[2] - lo[2])
    origins = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    dirs = np.broadcast_to(np.array([0.0, 0.0, -1.0]), origins.shape)
    hits = r.cast(origins, dirs)
    t = np.where(np.isfinite(hits.t_m), hits.t_m, 0.0).astype(np.float64)
    rgb = np.clip(np.rint(r.shade(origins + dirs * t[:, None], hits) * 255), 0, 255)
    rgb[hits.prim < 0] = 255
    return rgb.astype(np.uint8).reshape(h, w, 3)


def wall_segments(vertices: np.ndarray, faces: np.ndarray, z_m: float) -> np.ndarray:
    """(S, 2, 2) float64 metres: where the mesh crosses the horizontal plane at ``z_m``
    (walls as lines, thin walls and single-sided ones included)."""
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    seg = trimesh.intersections.mesh_plane(mesh, [0.0, 0.0, 1.0], [0.0, 0.0, float(z_m)])
    return np.asarray(seg, np.float64).reshape(-1, 2, 3)[..., :2]


def scene_plan(r: Renderer, sid: int, poses: np.ndarray) -> tuple[bytes, str]:
    """Scene ``sid``'s plan (north up, axes in metres, a scale bar): shaded from above,
    its walls cut at the cameras' median height (mid-height without cameras), and the
    camera positions of ``poses`` ((M, 4, 4) T_world_cam) with their headings."""
    lo, hi = (np.asarray(b, np.float64) for b in r.scene.bounds)
    cams = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    z_cut = float(np.median(cams[:, 2, 3])) if len(cams) else float(lo[2] + 0.5 * (hi[2] - lo[2]))
    seg = wall_segments(r.scene.vertices, r.scene.faces, z_cut)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    ext = np.maximum(hi[:2] - lo[:2], 1e-6)
    pad = 0.03 * span  # walls on the bounds stay in sight
    w_in = 4.6 if ext[0] >= ext[1] else max(2.8, 1.2 + 3.4 * ext[0] / ext[1])
    h_in = max(2.8, 1.7 + (w_in - 1.0) * ext[1] / ext[0])
    with charts.style():
        fig, axes = charts.new_figure(w_in, h_in)
        ax = axes[0, 0]
        ax.imshow(
            plan_image(r, lo, hi),
            extent=(lo[0], hi[0], lo[1], hi[1]),
            origin="upper",
            alpha=0.55,
            interpolation="bilinear",
        )
        ax.add_collection(
            LineCollection(
                list(seg), colors="black", linewidths=1.4, label=f"walls at z = {z_cut:.2f} m"
            )
        )
        if len(cams):
            xy = cams[:, :2, 3]
            fwd = cams[:, :2, 2]
            norm = np.linalg.norm(fwd, axis=1, keepdims=True)
            fwd = np.where(norm > 1e-9, fwd / np.maximum(norm, 1e-9), 0.0)
            ax.quiver(
                xy[:, 0],
                xy[:, 1],
                fwd[:, 0],
                fwd[:, 1],
                color=charts.CYCLE[1],
                angles="xy",
                scale_units="xy",
                scale=1.0 / (0.04 * span),
                width=0.004,
                headwidth=3,
                zorder=3,
            )
            ax.scatter(
                xy[:, 0],
                xy[:, 1],
                s=10,
                color=charts.CYCLE[1],
                zorder=4,
                label=f"cameras ({len(cams)}): position, heading",
            )
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.grid(False)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m, north)")
        ax.set_title(f"scene {sid}")
        charts.scale_bar(ax, span)
        fig.legend(loc="outside lower center", frameon=False, ncols=1)
        png = charts.png_bytes(fig)
    info = r.scene.info
    src = str(info.get("source", "")).replace("\\", "/").rsplit("/", 1)[-1] or "procedural"
    tex = 100 * float(r.scene.textured_faces().mean())
    remap = int(info.get("remapped_texels", 0)) + int(info.get("remapped_vertex_colors", 0))
    cap = (
        f"scene {sid}: {src}, {len(r.scene.faces):,} triangles, "
        f"{hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} x {hi[2] - lo[2]:.1f} m, "
        f"up {info.get('up_axis', 'z')}, textured {tex:.0f}%"
        + (f", {remap:,} red colours remapped" if remap else "")
    )
    return png, cap


def scene_plans(ctx: FinishedRun, scene_ids: np.ndarray, poses: np.ndarray) -> str:
    """A plan of each scene with its cameras, and what the importer assumed (source,
    triangles, up axis, textured share, remapped colours)."""
    scenes = ctx.ds.index["scenes"]
    items = []
    for sid in sorted(int(k) for k in scenes)[:THUMB_SCENES]:
        png, cap = scene_plan(ctx.renderer(sid), sid, poses[np.asarray(scene_ids) == sid])
        items.append(figure(png, cap))
    more = len(scenes) - len(items)
    return (
        "<h2>Scenes</h2><p>Each scene seen from above, shaded by its renderer (cut at "
        f"{int(100 * THUMB_CUT)}% of its height), its walls where the mesh crosses the "
        "cameras' height.</p>"
        + "".join(items)
        + (f"<p>... and {more} more scenes.</p>" if more > 0 else "")
    )
