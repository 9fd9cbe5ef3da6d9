"""The table ``datafactory bench`` prints from its results (:func:`print_table`): every
figure of :func:`datafactory.benchmarks.bench.run_bench`'s dict (a stage's cost also in
yardstick frames), and the backends side by side."""

from __future__ import annotations

STAGE_ROWS = [
    ("capture", "capture (RGB-D render)"),
    ("backproject", "back-projection"),
    ("paint", "painting (mesh + overlay: the ray caster builds its BVH)"),
    ("candidate_renders", "candidate renders (reference)"),
    ("cielab_counting", "CIELAB counting (reference)"),
    ("label_reference", "labels, reference labeller"),
    ("label_paint_fast", "labels, fast paint labeller (default)"),
    ("label_geometric_exact", "labels, geometric labeller, exact (stride 1)"),
    ("label_geometric", "labels, geometric labeller, adaptive (default stride)"),
    ("label_paint_fast_k81", "labels, K = 81, fast paint labeller"),
    ("label_geometric_exact_k81", "labels, K = 81, geometric labeller, exact"),
    ("label_geometric_k81", "labels, K = 81, geometric labeller, adaptive"),
    ("audit_density_sample", "dense audit sample (K = 9 + 81, audit.density_sample)"),
    ("write", "writing (zarr shard)"),
]


def print_table(res: dict) -> None:
    """Print ``res`` (:func:`~datafactory.benchmarks.bench.run_bench`'s figures) as tables."""
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=f"datafactory bench: {res['workload']['samples']} samples, K = {res['workload']['k']}, "
        f"{res['workload']['width']}x{res['workload']['height']}, medians of {res['workload']['repeats']}"
    )
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_column("frames", justify="right")
    sec = res["seconds_per_sample"]
    frame_s = res["yardstick"]["seconds"]
    t.add_row("yardstick: a 1-thread ray-cast RGB-D frame, ms", f"{1e3 * frame_s:.1f}", "1")
    for key, name in STAGE_ROWS:
        v = sec.get(key)
        t.add_row(
            f"{name}, ms/sample",
            "not yet available" if v is None else f"{1e3 * v:.1f}",
            "" if v is None else f"{v / frame_s:.2f}",
        )
    sps, fps = res["samples_per_s"], res["frames_per_sample"]
    t.add_row("samples/s, 1 worker", f"{sps['workers_1']:.2f}", f"{fps['workers_1']:.2f}")
    t.add_row("samples/s, 2 workers", f"{sps['workers_2']:.2f}", f"{fps['workers_2']:.2f}")
    for w, ys in res.get("yardstick_on_workers", {}).items():
        n = w.split("_")[1]
        t.add_row(
            f"yardstick timed on the {n} worker(s) at once, ms / frames a sample against it",
            f"{1e3 * ys['seconds']:.1f}",
            f"{fps[w + '_on_workers']:.2f}",
        )
    for w, ys in res.get("yardstick_on_workers_cpu", {}).items():
        n = w.split("_")[1]
        t.add_row(
            f"CPU clock, {n} worker(s): CPU ms a sample (frames) / a frame",
            f"{1e3 * res['worker_cpu_s_per_sample'][w]:.1f} / {1e3 * ys['seconds']:.1f}",
            f"{fps[w + '_cpu']:.2f}",
        )
    t.add_row(
        "samples/s, run_dataset(workers=2) incl. cluster start",
        f"{sps['run_dataset_workers_2']:.2f}",
        f"{fps['run_dataset_workers_2']:.2f}",
    )
    t.add_row("scaling efficiency 1 -> 2 workers", f"{res['scaling_efficiency_1_to_2']:.2f}")
    for key, name in (
        ("geometric_speedup_vs_paint", "geometric labeller (adaptive) speed-up vs fast paint"),
        ("geometric_exact_speedup_vs_paint", "geometric labeller (exact) speed-up vs fast paint"),
        (
            "geometric_speedup_vs_reference_paint",
            "geometric labeller (adaptive) speed-up vs reference paint",
        ),
    ):
        g = res.get(key)
        t.add_row(name, "n/a" if g is None else f"{g:.1f}x")
    a = res.get("geometric_adaptive")
    if a and a.get("rays_per_pixel") is not None:
        t.add_row(
            f"adaptive (stride {a['stride']}): rays cast per pixel", f"{a['rays_per_pixel']:.3f}"
        )
        for key, name in (("goto_px", "Goto"), ("lookat_px", "Lookat")):
            t.add_row(
                f"adaptive vs exact: {name} distance, px, median / max",
                f"{a[key]['median']:.3f} / {a[key]['max']:.3f}",
            )
        t.add_row(
            "adaptive vs exact: samples compared / non-exposing flag flips",
            f"{a['samples']} / {a['non_exposing_flips']}",
        )
        t.add_row(
            "adaptive vs exact: unseen count error per candidate, median / max",
            f"{a['count_abs']['median']:.0f} / {a['count_abs']['max']:.0f} px "
            f"({100 * a['count_rel']['median']:.2f}% / {100 * a['count_rel']['max']:.2f}%)",
        )
    for b, a in res.get("backend_agreement", {}).items():
        ref = a["reference"]
        t.add_row(
            f"{b} vs {ref}: pixels both hit or both miss, median / min",
            f"{100 * a['hit_agreement']['median']:.3f}% / {100 * _min(a['hit_agreement']):.3f}%",
        )
        t.add_row(
            f"{b} vs {ref}: hit pixels with depth within 1e-4, median",
            f"{100 * a['depth_within_1e-4']['median']:.3f}%",
        )
        for key, name in (("goto_px", "Goto"), ("lookat_px", "Lookat")):
            t.add_row(
                f"{b} vs {ref}: {name} distance, px, median / max",
                f"{a[key]['median']:.3f} / {a[key]['max']:.3f}",
            )
        t.add_row(
            f"{b} vs {ref}: samples compared / non-exposing flag flips",
            f"{a['samples']} / {a['non_exposing_flips']}",
        )
        t.add_row(
            f"{b} vs {ref}: unseen count error per candidate, median / max",
            f"{a['count_abs']['median']:.0f} / {a['count_abs']['max']:.0f} px "
            f"({100 * a['count_rel']['median']:.2f}% / {100 * a['count_rel']['max']:.2f}%)",
        )
    t.add_row(
        "fast paint labeller speed-up vs reference",
        f"{res['paint_fast_speedup_vs_reference']:.1f}x",
    )
    for w, v in res["peak_rss_mib_per_worker"].items():
        t.add_row(f"peak RSS per worker ({w} worker(s)), MiB", "?" if v is None else f"{v:.0f}")
    t.add_row("bytes per sample on disk", f"{res['bytes_per_sample']:,.0f}")
    m = res["machine"]
    Console().print(t)
    per = res.get("backends", {})
    if len(per) > 1:
        Console().print(_backend_table(per, res["workload"]))
    Console().print(
        f"machine: {m['nproc']} x {m['cpu']}, {m['ram_gib']} GiB, load at start {m['loadavg_at_start']}"
    )


def _min(mm: dict) -> float:
    return float(mm["min"]) if "min" in mm else float(mm["median"])


def _backend_table(per: dict, workload: dict):  # a rich Table
    """Every backend's stage costs and samples/s side by side, with the ratio to the ray
    caster's."""
    from rich.table import Table

    names = list(per)
    t = Table(title=f"backends: the same workload ({workload['samples']} samples), medians")
    t.add_column("figure")
    for b in names:
        t.add_column(b, justify="right")
    if "raycast" in per and len(names) > 1:
        t.add_column("raycast / other" if len(names) == 2 else "ratios", justify="right")

    def ratio(vals: list[float | None], faster_is_smaller: bool) -> str:
        base = vals[names.index("raycast")] if "raycast" in names else None
        out = []
        for b, v in zip(names, vals, strict=True):
            if b == "raycast" or base is None or v is None or v == 0:
                continue
            out.append(f"{(base / v) if faster_is_smaller else (v / base):.2f}x")
        return ", ".join(out)

    for key, name in STAGE_ROWS:
        vals = [per[b]["seconds_per_sample"].get(key) for b in names]
        if all(v is None for v in vals):
            continue
        cells = ["-" if v is None else f"{1e3 * v:.1f}" for v in vals]
        t.add_row(f"{name}, ms/sample", *cells, ratio(vals, True))
    for key, name in (
        ("workers_1", "samples/s, 1 worker"),
        ("workers_2", "samples/s, 2 workers"),
        ("run_dataset_workers_2", "samples/s, run_dataset(workers=2)"),
    ):
        vals = [per[b]["samples_per_s"][key] for b in names]
        t.add_row(name, *[f"{v:.2f}" for v in vals], ratio(vals, False))
        if all("frames_per_sample" in per[b] for b in names):
            for fk in (key, f"{key}_on_workers", f"{key}_cpu"):
                if all(fk in per[b]["frames_per_sample"] for b in names):
                    frames = [per[b]["frames_per_sample"][fk] for b in names]
                    t.add_row(f"  frames a sample ({fk})", *[f"{v:.2f}" for v in frames], "")
    return t
