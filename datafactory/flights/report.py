"""The QA page of a ``fly`` OUT: ``OUT/report/index.html``, self-contained.

Per mode: the table of every policy beside the paper's figures, the surface seen
against the step, and top-down maps over the floor plan of the first scene: the
voxels of obstacles (walls, furniture) seen by the flights shown, the floor seen, and
their trajectories (start dot, end cross where a flight collided, target star). Images
are drawn with OpenCV and embedded as PNG (:func:`datafactory.report.png_uri`). When the
page has loaded, an inline script sets ``document.title`` to the number of images that
decoded.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import cv2
import numpy as np

from datafactory.flights.fly import flight_path
from datafactory.flights.metrics import PAPER_MATCH, versus
from datafactory.flights.voxels import SceneVoxels
from datafactory.io.location import write_bytes_atomic
from datafactory.report import html_page, png_uri
from datafactory.scenes.mesh import SceneMesh

MAP_FLIGHTS = 6
"""Flights drawn per map (those in scene 0, lowest index first)."""
MAP_PX = 420
FONT = cv2.FONT_HERSHEY_SIMPLEX
COLOURS_BGR = [
    (200, 90, 30),
    (40, 40, 220),
    (30, 160, 30),
    (170, 40, 170),
    (0, 140, 230),
    (120, 120, 0),
]
POLICY_BGR = {"teacher": (40, 40, 220), "nbv": (200, 90, 30), "random": (120, 120, 120)}
POLICY_BGR["forward"] = (30, 160, 30)


def _pm(s: dict | None, fmt: str = ".1f", unit: str = "") -> str:
    if not s or s.get("mean") is None:
        return "n/a"
    return f"{format(s['mean'], fmt)}{unit} ± {format(s['std'], fmt)}{unit}"


def _row(cells: list[str], head: bool = False, cls: str = "") -> str:
    tag = "th" if head else "td"
    c = f' class="{cls}"' if cls else ""
    return f"<tr{c}>" + "".join(f"<{tag}>{x}</{tag}>" for x in cells) + "</tr>"


def head(at: list[str]) -> list[str]:
    return [
        "policy",
        "flights",
        "new voxels / pose",
        "surface voxels seen",
        *(f"seen after {k} steps" for k in at),
        *HEAD[4:],
    ]


HEAD = [
    "policy",
    "flights",
    "new voxels / pose",
    "surface voxels seen",
    "painted surface",
    "min distance to target",
    "steps",
    "collisions (mesh contact)",
    "blocked steps",
    "ends (why flights ended)",
    "step s (median: policy + sim)",
]


def policy_table(mode: str, rec: dict) -> str:
    at = sorted(
        {k for s in rec["policies"].values() for k in s.get("surface_seen_pct_at", {})}, key=int
    )
    rows = [_row(head(at), head=True)]
    for name, s in rec["policies"].items():
        st = s["step_s"]
        rows.append(
            _row(
                [
                    html.escape(name),
                    str(s["flights"]),
                    _pm(s["new_voxels_per_pose"]),
                    _pm(s["surface_seen_pct"], ".2f", "%"),
                    *(_pm(s.get("surface_seen_pct_at", {}).get(k), ".2f", "%") for k in at),
                    _pm(s["painted_pct"], ".2f", "%"),
                    _pm(s["min_distance_to_target_m"], ".2f", " m"),
                    _pm(s["steps"]),
                    f"{s['collisions']} ({s['contacts']})",
                    _pm(s.get("blocked_steps")),
                    html.escape(", ".join(f"{k} {v}" for k, v in s["ends"].items())),
                    "n/a"
                    if st["median"] is None
                    else f"{st['median']:.4f} ({s['policy_s']['median']:.4f} + "
                    f"{s['sim_s']['median']:.4f})",
                ]
            )
        )
    for paper_name, p in rec["paper"].items():
        ours = next((k for k, v in PAPER_MATCH.items() if v == paper_name), "")
        label = {"gotonet": "paper: GoToNet", "learn_to_score": "paper: Learn-to-Score"}[paper_name]
        rows.append(
            _row(
                [
                    f"{label} <small>(vs {ours})</small>",
                    "1000",
                    _pm(p["new_voxels_per_pose"], ".2f"),
                    _pm(p["surface_seen_pct"], ".2f", "%"),
                    *("n/a" for _ in at),
                    "not measured",
                    _pm(p["min_distance_to_target"], ".2f") + " (no unit)",
                    f"{p['steps'] / 1000:.1f}" if "steps" in p else "n/a",
                    "n/a",
                    "n/a",
                    "",
                    f"{p['step_s']} (RTX 2080 Max-Q)" if "step_s" in p else "n/a",
                ],
                cls="paper",
            )
        )
    lines = versus(rec["policies"])
    said = f"<p><b>{html.escape('; '.join(lines))}.</b></p>" if lines else ""
    return f"<table>{''.join(rows)}</table>{said}"


# -- images ----------------------------------------------------------------------------------
def _load(out: Path, mode: str, policy: str, index: int) -> dict | None:
    p = flight_path(out, mode, policy, index)
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except OSError:
        return None
    d["summary"] = json.loads(str(d["summary"]))
    return d


def bands(vox: SceneVoxels, floor_z: float, ceil_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(nz,) bool voxel layers drawn as obstacles (from 0.3 m above the floor to 60% of the
    height: below door lintels) and as the floor (within a voxel of it)."""
    g = vox.grid
    z = g.origin[2] + (np.arange(g.shape[2]) + 0.5) * g.voxel_m
    band = (z > floor_z + 0.3) & (z < floor_z + 0.6 * (ceil_z - floor_z))
    return band, np.abs(z - floor_z) <= g.voxel_m


def _to_px(xy: np.ndarray, vox: SceneVoxels, s: float, ny: int) -> np.ndarray:
    g = vox.grid
    c = (np.asarray(xy)[..., :2] - g.origin[:2]) / g.voxel_m
    return np.stack([c[..., 0] * s, (ny - c[..., 1]) * s], axis=-1)


def trajectory_map(vox: SceneVoxels, flights: list[dict], title: str) -> np.ndarray:
    """A top-down map of ``flights`` (loaded ``.npz`` dicts) over the floor plan."""
    g = vox.grid
    nx, ny, _ = g.shape
    # Floor and ceiling: the lowest and highest voxel layers at least half as full as the
    # fullest one (the big horizontal slabs).
    layers = vox.occupied.reshape(g.shape).sum(axis=(0, 1))
    full = np.flatnonzero(layers >= 0.5 * layers.max())
    floor_z = float(g.origin[2] + (full[0] + 0.5) * g.voxel_m)
    ceil_z = float(g.origin[2] + (full[-1] + 0.5) * g.voxel_m)
    band, low = bands(vox, floor_z, ceil_z)
    occ = vox.occupied.reshape(g.shape)
    obstacle = np.asarray(occ[:, :, band].any(axis=2), bool)
    floor = np.asarray(occ[:, :, low].any(axis=2), bool)
    seen = np.zeros(g.size, bool)
    for f in flights:
        seen[f["surface_seen"]] = True
    seen3 = seen.reshape(g.shape)
    seen_obst = np.asarray(seen3[:, :, band].any(axis=2), bool) & obstacle
    seen_floor = np.asarray(seen3[:, :, low].any(axis=2), bool) & ~obstacle
    img = np.full((ny, nx, 3), 250, np.uint8)
    img[(floor & ~obstacle).T[::-1]] = (235, 235, 235)
    img[seen_floor.T[::-1]] = (200, 235, 200)
    img[obstacle.T[::-1]] = (90, 90, 90)
    img[seen_obst.T[::-1]] = (0, 150, 255)
    s = MAP_PX / max(nx, ny)
    big = cv2.resize(img, (int(nx * s), int(ny * s)), interpolation=cv2.INTER_NEAREST)
    for k, f in enumerate(flights):
        col = COLOURS_BGR[k % len(COLOURS_BGR)]
        pts = _to_px(f["poses"][:, :3, 3], vox, s, ny)
        ip = np.round(pts).astype(np.int32)
        cv2.polylines(big, [ip.reshape(-1, 1, 2)], False, col, 2, cv2.LINE_AA)
        cv2.circle(big, tuple(int(v) for v in ip[0]), 5, col, -1, cv2.LINE_AA)
        if f["summary"]["collision"]:
            cv2.drawMarker(
                big, tuple(int(v) for v in ip[-1]), (0, 0, 0), cv2.MARKER_TILTED_CROSS, 14, 3
            )
            cv2.drawMarker(big, tuple(int(v) for v in ip[-1]), col, cv2.MARKER_TILTED_CROSS, 12, 2)
        tp = np.round(_to_px(f["target"], vox, s, ny)).astype(int)
        cv2.drawMarker(big, (int(tp[0]), int(tp[1])), col, cv2.MARKER_STAR, 12, 1, cv2.LINE_AA)
    bar = np.full((24, big.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, title, (4, 17), FONT, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
    return np.concatenate([bar, big], axis=0)


def coverage_chart(
    series: dict[str, list[np.ndarray]], title: str, w: int = 460, h: int = 260
) -> np.ndarray:
    """Mean surface voxels seen (%) against the step, one line per policy (a flight that
    ended keeps its last value)."""
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 48, 28, w - 12, h - 36
    cv2.putText(img, title, (x0, 18), FONT, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.rectangle(img, (x0, y0), (x1, y1), (120, 120, 120), 1)
    longest = max((len(c) for cs in series.values() for c in cs), default=1)
    means = {}
    for name, cs in series.items():
        if not cs:
            continue
        m = np.zeros(longest)
        for c in cs:
            m += np.concatenate([c, np.full(longest - len(c), c[-1])])
        means[name] = m / len(cs)
    top = max((float(m.max()) for m in means.values()), default=1.0) or 1.0
    for k, (name, m) in enumerate(means.items()):
        xs = x0 + (x1 - x0) * np.arange(longest) / max(1, longest - 1)
        ys = y1 - (y1 - y0) * m / top
        col = POLICY_BGR.get(name, COLOURS_BGR[k % len(COLOURS_BGR)])
        pts = np.stack([xs, ys], 1).round().astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, col, 2, cv2.LINE_AA)
        cv2.putText(img, name[:24], (x0 + 6, y0 + 16 + 15 * k), FONT, 0.42, col, 1, cv2.LINE_AA)
    for text, org in (
        (f"{top:.1f}%", (4, y0 + 8)),
        ("0", (30, y1)),
        ("step", ((x0 + x1) // 2 - 14, h - 10)),
        (str(longest - 1), (x1 - 20, y1 + 14)),
    ):
        cv2.putText(img, text, org, FONT, 0.38, (70, 70, 70), 1, cv2.LINE_AA)
    return img


def _img(bgr: np.ndarray, alt: str) -> str:
    a = html.escape(alt)
    return f'<img src="{png_uri(bgr)}" alt="{a}" title="{a}">'


def write_flights_report(out: Path | str, result: dict) -> Path:
    """Write ``OUT/report/index.html`` from ``flights.json`` content and the flight files."""
    out = Path(out)
    n = int(result["flights_per_policy"])
    fs = result["settings"]
    cam = result["camera"]
    body = [
        "<h1>Test flights</h1>",
        f"<p>{n} flights per policy and mode; camera {cam['width']}x{cam['height']} px, "
        f"{cam['fov_deg']:g} degree FOV; voxels {fs['voxel_m']:g} m (rays: every "
        f"{fs['ray_stride']} px); steps of {fs['step_m']:g} m, at most {fs['max_steps']}; stall: "
        f"&lt; {fs['stall_voxels']} new voxels for {fs['stall_steps']} steps; collision rule: "
        f"<b>{html.escape(fs['collision'])}</b>; teacher labels: "
        f"<b>{html.escape(result['labels_method'])}</b>. Manifest "
        f"<code>{result['manifest_hash'][:12]}</code>, code "
        f"<code>{html.escape(str(result['code_version']))}</code>, {result['cores']} cores.</p>",
        "<p>Mean ± std over flights. New voxels per pose: the voxels first seen at each pose "
        "after the start (a flight that ends after two poses can score high on it); seen "
        "after k steps: the surface seen by then, a flight that ended earlier keeping its "
        "last value (short flights cannot game it). Ends: max_steps (the cap), stall, bbox "
        "(crossed an obstacle's box), contact (through the mesh), blocked (no valid move "
        f"after turning a full circle). When blocked: <b>{html.escape(str(fs.get('blocked', 'fallback')))}</b>"
        f"{' by ' + format(fs['blocked_turn_deg'], 'g') + ' degrees' if fs.get('blocked') == 'turn' else ''}. Painted surface: the share of the surface facing free space that the "
        "captures painted (beyond the paper). The paper's distances carry no unit; its voxel "
        "size is not given, so voxel counts compare only between our policies.</p>",
    ]
    scene = SceneMesh.load(out / "scenes" / "scene-00000.npz")
    vox = SceneVoxels.of(scene.vertices, scene.faces, scene.bounds, float(fs["voxel_m"]))
    for mode, rec in result["modes"].items():
        body.append(f"<h2>{mode.upper()}</h2>")
        body.append(policy_table(mode, rec))
        maps, series = [], {}
        for name in rec["policies"]:
            loaded = [f for i in range(n) if (f := _load(out, mode, name, i)) is not None]
            series[name] = [
                100.0 * np.cumsum(f["new_surface"]) / max(1, vox.n_surface) for f in loaded
            ]
            shown = [f for f in loaded if f["summary"]["scene_id"] == 0][:MAP_FLIGHTS]
            if shown:
                maps.append(
                    _img(
                        trajectory_map(vox, shown, f"{mode} {name[:40]}: {len(shown)} flights"),
                        f"{mode} {name}",
                    )
                )
        body.append(_img(coverage_chart(series, f"{mode}: surface voxels seen"), "coverage"))
        body.append(
            "<p>Maps (scene 0): dark grey, obstacles; orange, obstacles seen; green, floor "
            "seen; lines, trajectories (dot: start, cross: collision, star: target).</p>"
        )
        body.append('<div class="maps">' + "".join(maps) + "</div>")
    page = html_page(
        body,
        "datafactory fly",
        "table { font-size: 13px; } td, th { padding: 3px 7px; }\n"
        "tr.paper td { background: #f7f3e8; color: #555; }",
    )
    path = out / "report" / "index.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, page.encode())
    return path
