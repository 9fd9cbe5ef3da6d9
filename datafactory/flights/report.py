"""The QA page of a ``fly`` OUT: ``OUT/report/index.html``, self-contained.

Per mode: the table of every policy beside the paper's figures, the surface seen against
the step (mean and spread per policy, with the coverage after the fixed steps of the
table), and top-down maps over the floor plan of the first scene, axes in metres with a
scale bar: the voxels of obstacles (walls, furniture) seen by the flights shown, the floor
seen, and their trajectories (start dot, end cross where a flight collided, target star).
Charts are drawn with matplotlib (:mod:`datafactory.reporting.charts`) and embedded as PNG.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from datafactory.flights.fly import flight_path
from datafactory.flights.metrics import PAPER_MATCH, versus
from datafactory.flights.voxels import SceneVoxels
from datafactory.io.location import write_bytes_atomic
from datafactory.reporting import charts
from datafactory.reporting.html import html_page, img
from datafactory.reporting.names import policy_label
from datafactory.scenes.mesh import SceneMesh

MAP_FLIGHTS = 6
"""Flights drawn per map (those in scene 0, lowest index first)."""
POLICY_COLOURS = {
    "teacher": "#d62728",
    "nbv": "#1f77b4",
    "nbv-moves": "#9ecae1",
    "random": "#7f7f7f",
    "forward": "#2ca02c",
    "forward-depth": "#98df8a",
}
"""A policy's colour on every chart (others take the next of :data:`FLIGHT_COLOURS`)."""
FLIGHT_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
MAP_COLOURS = {
    "floor": "#ebebeb",
    "floor seen": "#bfe6bf",
    "obstacle": "#5a5a5a",
    "obstacle seen": "#ff9600",
}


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
                    html.escape(policy_label(name)),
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
    d["index"] = index
    return d


def bands(vox: SceneVoxels, floor_z: float, ceil_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(nz,) bool voxel layers drawn as obstacles (from 0.3 m above the floor to 60% of the
    height: below door lintels) and as the floor (within a voxel of it)."""
    g = vox.grid
    z = g.origin[2] + (np.arange(g.shape[2]) + 0.5) * g.voxel_m
    band = (z > floor_z + 0.3) & (z < floor_z + 0.6 * (ceil_z - floor_z))
    return band, np.abs(z - floor_z) <= g.voxel_m


def _hex_rgb(c: str) -> tuple[int, int, int]:
    return int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)


def plan_rgb(vox: SceneVoxels, flights: list[dict]) -> np.ndarray:
    """(ny, nx, 3) uint8 RGB, row 0 at the lowest y: the floor plan in
    :data:`MAP_COLOURS`, what ``flights`` saw marked."""
    g = vox.grid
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
    nx, ny, _ = g.shape
    rgb = np.full((ny, nx, 3), 250, np.uint8)
    for mask, key in (
        (floor & ~obstacle, "floor"),
        (seen_floor, "floor seen"),
        (obstacle, "obstacle"),
        (seen_obst, "obstacle seen"),
    ):
        rgb[mask.T] = _hex_rgb(MAP_COLOURS[key])
    return rgb


def trajectory_map(vox: SceneVoxels, flights: list[dict], title: str) -> bytes:
    """PNG: a top-down map of ``flights`` (loaded ``.npz`` dicts) over the floor plan, axes
    in metres (x east, y north), a scale bar and a legend."""
    g = vox.grid
    nx, ny, _ = g.shape
    x0, y0 = float(g.origin[0]), float(g.origin[1])
    x1, y1 = x0 + nx * g.voxel_m, y0 + ny * g.voxel_m
    w_in = 3.8
    with charts.style():
        fig, axes = charts.new_figure(w_in, 1.8 + (w_in - 0.75) * (y1 - y0) / max(x1 - x0, 1e-6))
        ax = axes[0, 0]
        ax.imshow(plan_rgb(vox, flights), extent=(x0, x1, y0, y1), origin="lower")
        for k, f in enumerate(flights):
            col = FLIGHT_COLOURS[k % len(FLIGHT_COLOURS)]
            xy = f["poses"][:, :2, 3]
            ax.plot(xy[:, 0], xy[:, 1], color=col, linewidth=1.6, label=f"flight {f['index']}")
            ax.plot(*xy[0], marker="o", markersize=5, color=col)
            if f["summary"]["collision"]:
                ax.plot(*xy[-1], marker="X", markersize=8, color=col, markeredgecolor="black")
            ax.plot(*f["target"][:2], marker="*", markersize=10, color=col, markeredgecolor="k")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.grid(False)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(title)
        charts.scale_bar(ax, max(x1 - x0, y1 - y0))
        keys = [Patch(color=MAP_COLOURS[k], label=k) for k in MAP_COLOURS]
        marks = [
            Line2D([], [], marker="o", color="#444", linestyle="none", label="start"),
            Line2D(
                [],
                [],
                marker="X",
                color="#444",
                markeredgecolor="black",
                linestyle="none",
                label="collision",
            ),
            Line2D(
                [],
                [],
                marker="*",
                markersize=10,
                color="#444",
                markeredgecolor="k",
                linestyle="none",
                label="target",
            ),
        ]
        lines, _ = ax.get_legend_handles_labels()
        ax.legend(
            handles=[*lines, *keys, *marks],
            loc="upper center",
            bbox_to_anchor=(0.5, -0.14),
            ncols=3,
            frameon=False,
            fontsize=7,
        )
        return charts.png_bytes(fig)


def coverage_chart(
    series: dict[str, list[np.ndarray]], title: str, at: dict[str, dict] | None = None
) -> bytes:
    """PNG: surface voxels seen (% of the scene's) against the step, one line per policy
    (the mean over its flights, a flight that ended keeping its last value) in a band of
    one standard deviation; ``at`` (policy -> step -> {"mean", "std"}, the table's "seen
    after k steps") as points with error bars."""
    longest = max((len(c) for cs in series.values() for c in cs), default=1)
    with charts.style():
        fig, axes = charts.new_figure(7.4, 3.9)
        ax = axes[0, 0]
        extra = iter(FLIGHT_COLOURS[4:] + FLIGHT_COLOURS)
        for name, cs in series.items():
            if not cs:
                continue
            col = POLICY_COLOURS.get(name) or next(extra)
            m = np.stack([np.concatenate([c, np.full(longest - len(c), c[-1])]) for c in cs])
            steps = np.arange(longest)
            mean, std = m.mean(axis=0), m.std(axis=0)
            ax.plot(
                steps,
                mean,
                color=col,
                linewidth=1.8,
                label=f"{policy_label(name)} ({len(cs)} flights)",
            )
            ax.fill_between(steps, mean - std, mean + std, color=col, alpha=0.12, linewidth=0)
            pts = (at or {}).get(name, {})
            ks = sorted((int(k) for k, v in pts.items() if v and v.get("mean") is not None))
            if ks:
                ax.errorbar(
                    ks,
                    [pts[str(k)]["mean"] for k in ks],
                    yerr=[pts[str(k)]["std"] for k in ks],
                    fmt="o",
                    color=col,
                    markersize=5,
                    capsize=3,
                    markeredgecolor="white",
                )
        if any((at or {}).values()):
            ax.plot([], [], "o", color="#444", label="after k steps (the table): mean ± std")
        ax.set_xlim(0, max(longest - 1, 1))
        ax.set_ylim(bottom=0)
        ax.set_xlabel("step")
        ax.set_ylabel("surface voxels seen (% of the scene's)")
        ax.set_title(title)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        return charts.png_bytes(fig)


def checks_paragraph(fs: dict, modes: dict) -> str:
    """How the pilots tested their moves (``[flights]`` settings): the teacher's, and each
    model pilot's (with its sweep radius, margin and Goto), so a page says what it flew."""
    parts = [
        "the teacher "
        + (
            "tests its moves by the flight's collision rule"
            if fs.get("teacher_checks_moves")
            else "does not test its moves"
        )
    ]
    flown = {p for rec in modes.values() for p in rec["policies"]}
    if flown & {"nbv", "nbv-moves", "forward"}:
        parts.append("nbv and forward test theirs by the same rule")
    if "forward-depth" in flown:
        parts.append("forward-depth tests its moves on the depth camera alone")
    if "teacher-map" in flown:
        parts.append(
            "teacher-map flies the teacher's labels, and turns in place where its own map of "
            "the flight scores a turn above every safe move (nbv's scores)"
        )
    if any(p.startswith("model") for rec in modes.values() for p in rec["policies"]):
        if fs.get("model_checks_moves"):
            radius = max(float(fs.get("model_check_radius_m", 0.0)), _sweep_m(fs))
            how = (
                f"checks each move against its own depth (swept radius {radius:g} m, margin "
                f"{float(fs.get('model_check_margin_m', 0.0)):g} m)"
            )
        else:
            how = "does not check its moves"
        layer = {
            "collider": "the flight's collision rule",
            "depth-camera": "the body's sweep through the depth camera's image",
        }.get(str(fs.get("model_safety", "none")))
        if layer is not None:
            how += f", and {layer} vetoes its moves (the safety layer)"
        parts.append(
            f"a model pilot {how}; its Goto: {html.escape(str(fs.get('model_goto', 'regressed')))}"
        )
    return "<p>Move checks: " + "; ".join(parts) + ".</p>"


def _sweep_m(fs: dict) -> float:
    """The radius every move check swept in flights of the recorded settings ``fs``."""
    from datafactory.config.flights import FlightsSection
    from datafactory.flights.dynamics import sweep_radius_m

    known = {k: v for k, v in fs.items() if k in FlightsSection.model_fields}
    return sweep_radius_m(FlightsSection(**known))


def dynamics_paragraph(fs: dict) -> str:
    """How the commands were flown (``[flights] dynamics``), and what every move check swept."""
    dyn = str(fs.get("dynamics", "kinematic"))
    if dyn != "pybullet":
        return (
            "<p>Dynamics: <b>kinematic</b> (the paper's point camera jumps to each commanded "
            "pose; every move check tests the segment).</p>"
        )
    from datafactory.flights.dynamics import CRAZYFLIE

    sweep = _sweep_m(fs)
    return (
        "<p>Dynamics: <b>pybullet</b>: a sphere body of "
        f"{float(fs['drone_radius_m']):g} m flown along a minimum-jerk reference (at most "
        f"{float(fs.get('max_speed_mps', 2.0)):g} m/s and "
        f"{float(fs.get('max_accel_mps2', 3.0)):g} m/s&sup2;) by a PID controller at "
        f"{CRAZYFLIE.rate_hz} Hz; every move check sweeps {sweep:g} m (the body plus the "
        f"{CRAZYFLIE.tracking_bound_m:g} m tracking bound) along the move.</p>"
    )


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
        f"<b>{html.escape(result['labels_method'])}</b>, counting unseen "
        f"<b>{html.escape(result.get('labels_count', 'pixels'))}</b>. Manifest "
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
        dynamics_paragraph(fs),
        checks_paragraph(fs, result["modes"]),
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
                100.0
                * np.cumsum(f["new_surface"])
                / max(1, int(f["summary"].get("surface_voxels", vox.n_surface)))
                for f in loaded
            ]
            shown = [f for f in loaded if f["summary"]["scene_id"] == 0][:MAP_FLIGHTS]
            if shown:
                maps.append(
                    img(
                        trajectory_map(
                            vox,
                            shown,
                            f"{mode} {name[:40]}: {len(shown)} flight{'s' if len(shown) > 1 else ''}",
                        ),
                        f"{mode} {name}",
                    )
                )
        at = {k: v.get("surface_seen_pct_at", {}) for k, v in rec["policies"].items()}
        body.append(img(coverage_chart(series, f"{mode}: surface seen", at), "coverage"))
        body.append(f"<h3>{mode.upper()} flights in scene 0</h3>")
        body.append('<div class="maps">' + "".join(maps) + "</div>")
    page = html_page(
        body,
        "datafactory fly",
        "table { font-size: 13px; } td, th { padding: 3px 7px; }\n"
        "tr.paper td { background: #f7f3e8; color: #555; }",
        title=f"datafactory fly: {out.name}",
    )
    path = out / "report" / "index.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, page.encode())
    return path
