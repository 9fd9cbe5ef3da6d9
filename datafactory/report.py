"""`datafactory report DIR`: one self-contained HTML page to look at a run.

``DIR/report/index.html`` with every image embedded as a base64 PNG (drawn with numpy and
OpenCV; no plotting library): sample mosaics like the paper's Figure 1 (RGB with Goto and
Lookat crosshairs, depth, the painted view from the best candidate, the candidate grid
with its counts), Goto and Lookat heatmaps, the non-exposing rate, the unseen fractions,
a ΔE histogram, per-shard timings and the audits' tables (when ``DIR/audit/*.json`` exist).
When the page has loaded, an inline script sets ``document.title`` to the number of
images that decoded (a browser test reads it).
"""

from __future__ import annotations

import base64
import html
import json

import cv2
import numpy as np

from datafactory.camera import Pose
from datafactory.io.location import Location, as_location, write_bytes_atomic
from datafactory.io.run import FinishedRun
from datafactory.render.base import PAINT_RGB
from datafactory.stages.candidates import candidate_poses
from datafactory.stages.count import delta_e
from datafactory.stages.paint import paint_reference

GOTO_BGR = (60, 220, 60)  # green
LOOKAT_BGR = (255, 170, 0)  # azure; both far from the red paint
FONT = cv2.FONT_HERSHEY_SIMPLEX
MOSAIC_SAMPLES = 4
DELTA_E_SAMPLES = 2
PANEL_PX = 224


def png_uri(bgr: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    assert ok
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _img(bgr: np.ndarray, alt: str) -> str:
    return f'<img src="{png_uri(bgr)}" alt="{html.escape(alt)}" title="{html.escape(alt)}">'


def _scale(img: np.ndarray) -> np.ndarray:
    s = max(1, PANEL_PX // img.shape[1])
    return cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST) if s > 1 else img


def _label(img: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (4, 16), FONT, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], axis=0)


def depth_bgr(depth_m: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_m, np.float64)
    top = d.max() if d.max() > 0 else 1.0
    out = cv2.applyColorMap(np.clip(d / top * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[d <= 0] = 0
    return out


def _pt(p: np.ndarray, s: float) -> tuple[int, int]:
    return int(round((float(p[0]) + 0.5) * s - 0.5)), int(round((float(p[1]) + 0.5) * s - 0.5))


def crosshairs(rgb: np.ndarray, goto: np.ndarray, lookat: np.ndarray) -> np.ndarray:
    img = _scale(np.ascontiguousarray(rgb[..., ::-1]))
    s = img.shape[1] / rgb.shape[1]
    for p, col in ((goto, GOTO_BGR), (lookat, LOOKAT_BGR)):
        if np.all(np.isfinite(p)):
            c = _pt(p, s)
            cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 22, 4, cv2.LINE_AA)
            cv2.drawMarker(img, c, col, cv2.MARKER_CROSS, 20, 2, cv2.LINE_AA)
    return img


def candidate_grid(
    rgb: np.ndarray, pixels: np.ndarray, counts: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    img = (_scale(np.ascontiguousarray(rgb[..., ::-1])).astype(np.float32) * 0.55).astype(np.uint8)
    s = img.shape[1] / rgb.shape[1]
    top = max(int(np.max(counts)), 1)
    for p, n, ok in zip(pixels, counts, valid, strict=True):
        c = _pt(p, s)
        if not ok:
            cv2.drawMarker(img, c, (150, 150, 150), cv2.MARKER_TILTED_CROSS, 12, 2, cv2.LINE_AA)
            continue
        r = 3 + int(9 * np.sqrt(n / top))
        cv2.circle(img, c, r, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(
            img, str(int(n)), (c[0] - 12, c[1] - r - 3), FONT, 0.42, (255, 255, 255), 1, cv2.LINE_AA
        )
    return img


# -- charts --------------------------------------------------------------------------------
def _axes(
    w: int, h: int, title: str, xlabel: str, ylabel: str
) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 56, 28, w - 14, h - 44  # plot area
    cv2.putText(img, title, (x0, 18), FONT, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.line(img, (x0, y1), (x1, y1), (60, 60, 60), 1)
    cv2.line(img, (x0, y0), (x0, y1), (60, 60, 60), 1)
    (tw, _), _ = cv2.getTextSize(xlabel, FONT, 0.42, 1)
    cv2.putText(img, xlabel, ((x0 + x1 - tw) // 2, h - 8), FONT, 0.42, (40, 40, 40), 1, cv2.LINE_AA)
    yl = np.full((18, y1 - y0, 3), 255, np.uint8)
    (tw, _), _ = cv2.getTextSize(ylabel, FONT, 0.42, 1)
    cv2.putText(
        yl, ylabel, (max(0, (y1 - y0 - tw) // 2), 13), FONT, 0.42, (40, 40, 40), 1, cv2.LINE_AA
    )
    img[y0:y1, 4:22] = cv2.rotate(yl, cv2.ROTATE_90_COUNTERCLOCKWISE)
    return img, (x0, y0, x1, y1)


def _tick(img: np.ndarray, text: str, org: tuple[int, int]) -> None:
    cv2.putText(img, text, org, FONT, 0.36, (70, 70, 70), 1, cv2.LINE_AA)


def histogram(
    values: np.ndarray,
    bins: int,
    rng: tuple[float, float],
    title: str,
    xlabel: str,
    vline: float | None = None,
    w: int = 420,
    h: int = 240,
) -> np.ndarray:
    """A bar chart of ``values`` (counts on y) with min/max ticks and an optional marker line."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    counts, edges = np.histogram(v, bins=bins, range=rng)
    img, (x0, y0, x1, y1) = _axes(w, h, title, xlabel, "count")
    top = max(int(counts.max()) if counts.size else 1, 1)
    bw = (x1 - x0) / bins
    for i, c in enumerate(counts):
        if c:
            xa, xb = int(x0 + i * bw) + 1, int(x0 + (i + 1) * bw) - 1
            cv2.rectangle(
                img, (xa, int(y1 - (y1 - y0) * c / top)), (max(xa, xb), y1 - 1), (180, 120, 40), -1
            )
    _tick(img, f"{edges[0]:.3g}", (x0 - 4, y1 + 14))
    s = f"{edges[-1]:.3g}"
    _tick(img, s, (x1 - 8 * len(s), y1 + 14))
    _tick(img, str(top), (x0 - 8 * len(str(top)) - 4, y0 + 8))
    _tick(img, "0", (x0 - 12, y1))
    if vline is not None and rng[0] <= vline <= rng[1]:
        xv = int(x0 + (vline - rng[0]) / (rng[1] - rng[0]) * (x1 - x0))
        cv2.line(img, (xv, y0), (xv, y1), (40, 40, 220), 2)
        _tick(img, f"{vline:g}", (xv + 3, y0 + 10))
    return img


def heatmap(points: np.ndarray, width: int, height: int, title: str, bins: int = 16) -> np.ndarray:
    """Where points (N, 2) (x, y) fall in a W x H image: a 2D histogram, colour-mapped."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(1)]
    by = max(1, round(bins * height / width))
    hist, _, _ = np.histogram2d(
        p[:, 1], p[:, 0], bins=(by, bins), range=((-0.5, height - 0.5), (-0.5, width - 0.5))
    )
    ph = 200
    pw = int(ph * width / height)
    img, (x0, y0, x1, y1) = _axes(pw + 90, ph + 72, title, "x (px)", "y (px)")
    top = hist.max() if hist.max() > 0 else 1.0
    cm = cv2.applyColorMap((hist / top * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    area = cv2.resize(cm, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST)
    img[y0:y1, x0:x1] = area
    _tick(img, "0", (x0 - 4, y1 + 14))
    _tick(img, str(width - 1), (x1 - 20, y1 + 14))
    _tick(img, "0", (x0 - 14, y0 + 10))
    _tick(img, str(height - 1), (x0 - 30, y1))
    cv2.putText(img, f"max {int(top)}", (x1 - 60, 18), FONT, 0.38, (70, 70, 70), 1, cv2.LINE_AA)
    return img


# -- the page ---------------------------------------------------------------------------
def _table(rows: list[list], head: list[str]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _f(x, fmt: str = ".3f") -> str:  # noqa: ANN001
    return "n/a" if x is None else format(x, fmt)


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
            + _table(rows, ["", "this run (screen diagonals)", "paper"])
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
            + _table(rows, ["per sample", "median", "mean", "max"])
            + f"<p>Median IoU {verdict} the required {v.get('iou_required_median')}; "
            f"{v['samples']} samples, {v['candidates']} candidates.</p>"
            + "<h3>Where they disagree</h3>"
            + _table(dis, ["category", "paint only", "geometric only", "share"])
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


def _mosaics(ctx: FinishedRun, arrays: dict, n: int) -> tuple[str, list[np.ndarray]]:
    intr, man = ctx.intr, ctx.man
    rows, cand_frames = [], []
    pixels = arrays["candidate_pixels"]
    for i in range(min(n, len(ctx.ds))):
        s = ctx.ds[i]
        depth, pose, rgb = s["depth"], Pose(s["pose"]), s["rgb"]
        counts, valid = s["unseen_count"], s["candidate_valid"]
        renderer = ctx.renderer(int(s["scene_id"]))
        pm = paint_reference(depth, intr, pose, man.labels)
        overlay = renderer.make_overlay(pm.vertices, pm.faces)
        poses = candidate_poses(pose, intr, pixels, man.labels.step_m)
        best = int(np.argmax(counts))
        view_pose = Pose(poses[best]) if counts[best] > 0 else pose
        painted = renderer.render(intr, view_pose, overlay)
        if i < DELTA_E_SAMPLES:
            for k in np.flatnonzero(valid):
                f = painted if k == best else renderer.render(intr, Pose(poses[k]), overlay)
                cand_frames.append(f.rgb[f.depth_m > 0])
        ne = " (non-exposing)" if bool(s["non_exposing"]) else ""
        panels = [
            _label(crosshairs(rgb, s["goto"], s["lookat"]), f"#{i} RGB, Goto + Lookat{ne}"),
            _label(_scale(depth_bgr(depth)), f"depth, max {float(depth.max()):.2f} m"),
            _label(
                _scale(np.ascontiguousarray(painted.rgb[..., ::-1])),
                f"painted, from candidate {best}",
            ),
            _label(candidate_grid(rgb, pixels, counts, valid), "candidates: unseen pixels"),
        ]
        gap = np.full((panels[0].shape[0], 6, 3), 255, np.uint8)
        row = np.concatenate([x for p in panels for x in (p, gap)][:-1], axis=1)
        rows.append(_img(row, f"sample {i} mosaic"))
    legend = (
        '<p class="legend"><span style="color:rgb(60,220,60)">&#10010; Goto</span> &nbsp; '
        '<span style="color:rgb(0,170,255)">&#10010; Lookat</span> &nbsp; red = painted (seen from the capture)</p>'
    )
    return legend + "".join(f"<div>{r}</div>" for r in rows), cand_frames


def html_page(body: list[str], what: str, extra_css: str = "") -> str:
    """A self-contained QA page: the house style, ``body``'s HTML, a footer naming ``what``
    made it. The title counts the images that decoded (the browser test reads it)."""
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>loading</title>
<style>
body {{ font: 14px/1.45 system-ui, sans-serif; margin: 24px; color: #222; max-width: 1180px; }}
h1 {{ font-size: 22px; }} h2 {{ font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ddd; }}
img {{ margin: 4px; vertical-align: top; max-width: 100%; }}
table {{ border-collapse: collapse; margin: 8px 0; }}
td, th {{ border: 1px solid #ccc; padding: 3px 9px; text-align: right; }}
th {{ background: #f2f2f2; }} td:first-child {{ text-align: left; }}
{extra_css}
</style></head>
<body onload="document.title = String(Array.from(document.images).filter(i => i.naturalWidth > 0).length)">
{"".join(body)}
<p><small>{what}; images drawn with OpenCV, embedded as PNG.</small></p>
</body></html>
"""


def write_report(root: Location | str) -> Location:
    """Write ``DIR/report/index.html`` for a finished run; returns its path."""
    root = as_location(root)
    ctx = FinishedRun(root)
    intr, man = ctx.intr, ctx.man
    names = set(ctx.ds.shards[0].array_keys())
    has_labels = "goto" in names
    body = [
        f"<h1>{html.escape(ctx.ds.index.get('name', root.name))}</h1>",
        f"<p>{len(ctx.ds)} samples in {len(ctx.ds.index['shards'])} shards, {intr.width}x{intr.height} px, "
        f"labels: {html.escape(man.labels.method) if has_labels else 'none'}, rendered by "
        f"<code>{html.escape(man.render.backend)}</code>; manifest "
        f"<code>{ctx.ds.index.get('manifest_hash', '')[:12]}</code>, code "
        f"<code>{html.escape(str(ctx.ds.index.get('code_version', '')))}</code>.</p>",
    ]
    if has_labels:
        arrays = {
            k: ctx.ds.array(k)
            for k in ("goto", "lookat", "unseen_count", "candidate_valid", "non_exposing")
        }
        arrays["candidate_pixels"] = ctx.ds.shard_array("candidate_pixels")
        mosaics, frames = _mosaics(ctx, arrays, MOSAIC_SAMPLES)
        body += ["<h2>Samples</h2>", mosaics]
        ne_rate = float(arrays["non_exposing"].mean())
        frac = arrays["unseen_count"][arrays["candidate_valid"]] / float(intr.width * intr.height)
        de = (
            delta_e(np.concatenate(frames).reshape(-1, 1, 3), PAINT_RGB).ravel()
            if frames
            else np.zeros(0)
        )
        charts = [
            heatmap(arrays["goto"], intr.width, intr.height, "Goto positions"),
            heatmap(arrays["lookat"], intr.width, intr.height, "Lookat positions"),
            histogram(
                frac,
                25,
                (0.0, max(0.05, float(frac.max()) if frac.size else 0.05)),
                "Unseen fraction per valid candidate",
                "unseen pixels / image pixels",
                vline=man.labels.non_exposing_fraction,
            ),
            histogram(
                de,
                30,
                (0.0, 150.0),
                f"dE76 from the paint colour ({DELTA_E_SAMPLES} samples' candidates)",
                "dE (CIE76)",
                vline=man.labels.delta_e_threshold,
            ),
        ]
        body += [
            "<h2>Labels</h2>",
            f"<p>Non-exposing rate: <b>{100 * ne_rate:.1f}%</b> "
            f"({int(arrays['non_exposing'].sum())} of {len(arrays['non_exposing'])}); valid candidates "
            f"{100 * float(arrays['candidate_valid'].mean()):.1f}%; unseen fraction median "
            f"{_f(float(np.median(frac)) if frac.size else None)}. The marker lines are the non-exposing "
            f"fraction and the ΔE threshold.</p>",
            '<div class="charts">' + "".join(_img(c, "chart") for c in charts) + "</div>",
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
        _table(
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
    body += [_scene_thumbnails(ctx)]
    body += [_audit_sections(root)]
    page = html_page(body, "datafactory report", ".legend { font-weight: 600; }")
    out = root / "report"
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    write_bytes_atomic(path, page.encode())
    return path


THUMB_SCENES = 12
"""Scenes shown as plan thumbnails (the first ones of a big scene set)."""
THUMB_PX = 220
THUMB_CUT = 0.6
"""The plan is cut at this fraction of the scene's height (below ceilings, above furniture)."""


def _scene_thumbnails(ctx: FinishedRun) -> str:
    """A cut-away plan of each scene: orthographic rays straight down from
    :data:`THUMB_CUT` of its height, shaded by its renderer (textures and all), with what
    the importer assumed (source, triangles, up axis, textured share, remapped colours)."""
    scenes = ctx.ds.index["scenes"]
    items = []
    for sid in sorted((int(k) for k in scenes), key=int)[:THUMB_SCENES]:
        r = ctx.renderer(sid)
        lo, hi = r.scene.bounds
        ext = np.maximum(hi[:2] - lo[:2], 1e-6)
        w = THUMB_PX if ext[0] >= ext[1] else max(8, int(THUMB_PX * ext[0] / ext[1]))
        h = THUMB_PX if ext[1] > ext[0] else max(8, int(THUMB_PX * ext[1] / ext[0]))
        xs = lo[0] + (np.arange(w) + 0.5) / w * ext[0]
        ys = hi[1] - (np.arange(h) + 0.5) / h * ext[1]  # image up = +y (north)
        gx, gy = np.meshgrid(xs, ys)
        z = lo[2] + THUMB_CUT * (hi[2] - lo[2])
        origins = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
        dirs = np.broadcast_to(np.array([0.0, 0.0, -1.0]), origins.shape)
        hits = r.cast(origins, dirs)
        t = np.where(np.isfinite(hits.t_m), hits.t_m, 0.0).astype(np.float64)
        rgb = np.clip(np.rint(r.shade(origins + dirs * t[:, None], hits) * 255), 0, 255)
        rgb[hits.prim < 0] = 255
        img = _scale(np.ascontiguousarray(rgb.astype(np.uint8).reshape(h, w, 3)[..., ::-1]))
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
        items.append(
            f'<figure style="display:inline-block;margin:4px">{_img(img, cap)}'
            f"<figcaption><small>{html.escape(cap)}</small></figcaption></figure>"
        )
    more = len(scenes) - len(items)
    return (
        "<h2>Scenes</h2><p>Each scene cut away at "
        f"{int(100 * THUMB_CUT)}% of its height and seen from above (north up), as the "
        "renderer shades it.</p>"
        + "".join(items)
        + (f"<p>... and {more} more scenes.</p>" if more > 0 else "")
    )
