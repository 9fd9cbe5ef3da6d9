"""Held-out RMSE against the dataset's size at a fixed budget: ``python -m datafactory.train.curve``.

For each size n, :func:`datafactory.train.trainer.train` runs the ``--config``'s
``[train]`` on a seeded subset of n of the training scenes' samples (``train_samples``),
validated on the same held-out scenes, with the same number of samples seen
(``epochs`` x ``samples_per_epoch``, so the same CPU cost whatever n). ``OUT/nN/`` is
each size's training folder; ``OUT/curve.json`` the points and ``OUT/qa/index.html``
the curve (:func:`datafactory.train.qa.write_curve_page`).

    python -m datafactory.train.curve out/train-explorer --config manifests/train-explorer.toml \\
        --sizes 1000,2000,4000 --out out/train-explorer-curve
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from datafactory.config import derive
from datafactory.io.atomic import write_json
from datafactory.train.config import TrainSection
from datafactory.train.trainer import train

POINT_KEYS = (
    "rmse_px_gt_depth",
    "rmse_px_pred_depth",
    "rmse_224px_gt_depth",
    "rmse_224px_pred_depth",
    "depth_abs_rel",
    "blocked_precision_pred_depth",
    "blocked_recall_pred_depth",
)


def size_curve(run_dir: Path, out: Path, cfg: TrainSection, sizes: list[int]) -> dict:
    """Train once per size (resuming a size whose folder holds a finished run); returns
    ``curve.json``'s dict."""
    points = []
    for n in sizes:
        sub = out / f"n{n}"
        c = derive(cfg, train_samples=n)
        t0 = time.perf_counter()
        done = sub / "metrics.json"
        if done.is_file() and (sub / "checkpoints" / "last.pt").is_file():
            m = train(run_dir, sub, c, resume=True)
        else:
            m = train(run_dir, sub, c)
        point = {
            "train_samples": m["info"]["train_samples"],
            "samples_seen": sum(h["train_samples"] for h in m["history"]),
            "train_s": m["train_s_total"],
            "wall_s": time.perf_counter() - t0,
            **{k: m["final"].get(k) for k in POINT_KEYS},
        }
        points.append(point)
        curve = {
            "run_dir": str(run_dir),
            "val_samples": m["info"]["val_samples"],
            "val_scenes": m["info"]["val_scenes"],
            "baselines": m["baselines"],
            "train": c.model_dump(mode="json", exclude={"train_samples"}),
            "points": points,
        }
        write_json(out / "curve.json", curve)
        from datafactory.train.qa import write_curve_page

        write_curve_page(out, curve)
    return curve


def main(argv: list[str] | None = None) -> None:
    from datafactory.train.settings import train_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--sizes", required=True, help="comma-separated training-set sizes")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, help="the budget: epochs of samples_per_epoch each")
    a = ap.parse_args(argv)
    cfg = train_config(a.run_dir, a.config)
    if a.epochs is not None:
        cfg = derive(cfg, epochs=a.epochs)
    curve = size_curve(a.run_dir, a.out, cfg, [int(v) for v in a.sizes.split(",")])
    for p in curve["points"]:
        print(  # noqa: T201 - the command's report
            f"{p['train_samples']} samples: RMSE {p['rmse_px_pred_depth']:.2f} px predicted "
            f"depth ({p['rmse_224px_pred_depth']:.2f} in 224 px), {p['rmse_px_gt_depth']:.2f} "
            f"px ground-truth depth; {p['samples_seen']} seen in {p['train_s']:.0f} s"
        )


if __name__ == "__main__":  # pragma: no cover
    main()
