"""``OUT/qa/``: the training run's QA page (loss curves and validation samples).

``qa/loss_curves.png`` (also embedded in ``qa/index.html``): per epoch, the depth loss
(train and validation; in a stage that trains no depth net, whose depth loss would be one
flat line, the blocked head's held-out precision and recall instead), the pixel loss (train
MSE in [-1, 1] units) and the validation RMSE beside the paper's figure
(:data:`~datafactory.train.metrics.PAPER_RMSE_224PX`) and the image-blind baselines. Drawn with matplotlib (:mod:`datafactory.reporting.charts`), as the
run report is.
"""

from __future__ import annotations

import html
from pathlib import Path

import cv2
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.ticker import MaxNLocator

from datafactory.manifest import LabelsSection
from datafactory.reporting import charts
from datafactory.reporting.html import png_uri
from datafactory.reporting.images import crosshairs, depth_bgr
from datafactory.train.config import TrainSection
from datafactory.train.data import RunSamples
from datafactory.train.metrics import PAPER_RMSE_224PX
from datafactory.train.nets import GoToNet, as_input
from datafactory.train.transforms import from_unit

QA_SAMPLES = 4


def _chart_axes(
    ax: Axes,
    series: dict[str, list[float | None]],
    title: str,
    hlines: dict[str, float] | None,
    x: list[float] | None,
    xlabel: str,
    ylabel: str,
    x_ends: tuple[str, str] | None = None,
) -> None:
    charts.lines(ax, series, x=x, hlines=hlines)
    n = max((len(s) for s in series.values()), default=1)
    if x_ends is not None and x is None:  # evenly spaced points that are not epochs
        ax.set_xticks([1, n], list(x_ends))
    elif x is None:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncols=2, frameon=False)


def line_chart(
    series: dict[str, list[float | None]],
    title: str,
    hlines: dict[str, float] | None = None,
    w: int = 460,
    h: int = 300,
    x_ends: tuple[str, str] | None = None,
    x: list[float] | None = None,
    xlabel: str | None = None,
    ylabel: str = "",
) -> np.ndarray:
    """(h, w, 3) uint8 BGR, drawn by matplotlib: each series against ``x`` (epoch 1..n when
    not given; None = missing point), with named horizontal reference lines in the legend;
    ``x_ends`` labels the x axis's two ends instead (evenly spaced points that are not
    epochs; no x label unless ``xlabel``)."""
    if xlabel is None:
        xlabel = "" if x_ends is not None and x is None else "epoch"
    with charts.style():
        fig, axes = charts.new_figure(w / charts.DPI, h / charts.DPI)
        _chart_axes(axes[0, 0], series, title, hlines, x, xlabel, ylabel, x_ends)
        return charts.bgr(fig)


Panel = tuple[dict[str, list[float | None]], str, dict[str, float] | None, str]
"""One chart of :func:`loss_curves`: (series by name, title, reference lines, y label)."""


def loss_panels(metrics: dict) -> list[Panel]:
    """The three charts of :func:`loss_curves`, from ``metrics.json``'s history: the depth
    loss (in a stage that trains no depth net, the blocked head's held-out precision and
    recall instead), the pixel losses, and the validation RMSE."""
    hist = metrics["history"]

    def col(key: str) -> list[float | None]:
        return [r.get(key) for r in hist]

    # the RMSE in pixels of a 224 x 224 image, where the paper's figure is comparable
    # (camera pixels for a metrics file written before the 224 figure)
    u = (
        "224px"
        if hist
        and hist[-1].get("val_rmse_224px_pred_depth", hist[-1].get("val_rmse_224px_gt_depth"))
        is not None
        else "px"
    )
    single = col(f"val_rmse_{u}_pred_depth_single")
    has_single = any(v is not None for v in single)
    if any(v is not None for v in col("train_depth_loss")):
        first: Panel = (
            {"train depth loss": col("train_depth_loss"), "val depth loss": col("val_depth_loss")},
            "depth net: SSIM + edges + 0.1 L1 on 1000/depth",
            None,
            "loss",
        )
    else:
        # a pixel stage (a frozen or no depth net): a depth loss would be one flat line,
        # so the panel shows what this stage learns beside the pixels, the blocked head
        src = "pred" if any(v is not None for v in col("val_blocked_recall_pred_depth")) else "gt"
        first = (
            {
                "precision": col(f"val_blocked_precision_{src}_depth"),
                "recall": col(f"val_blocked_recall_{src}_depth"),
            },
            f"blocked head, held out, {'predicted' if src == 'pred' else 'true'} depth (p > 1/2)",
            None,
            "",
        )
    return [
        first,
        (
            {
                "train pixel MSE": col("train_pixel_loss"),
                "train blocked BCE": col("train_blocked_loss"),
            },
            "pixel net: MSE ([-1, 1] units), blocked BCE",
            None,
            "loss",
        ),
        (
            {
                "val RMSE, gt depth": col(f"val_rmse_{u}_gt_depth"),
                "val RMSE, predicted depth": col(f"val_rmse_{u}_pred_depth"),
                # [train] test_flip: the figures above are flip-averaged; the single pass
                **({"val RMSE, predicted depth, single pass": single} if has_single else {}),
            },
            "validation RMSE (Goto and Lookat)",
            {
                **({"paper": float(metrics["paper_rmse_px"])} if u == "224px" else {}),
                **(
                    {"mean label": float(metrics["baselines"][f"mean_label_rmse_{u}"])}
                    if f"mean_label_rmse_{u}" in metrics["baselines"]
                    else {}
                ),
            },
            "RMSE (px of 224 x 224)" if u == "224px" else "RMSE (camera px)",
        ),
    ]


def loss_curves(metrics: dict) -> np.ndarray:
    """The three charts of :func:`loss_panels` side by side, one matplotlib figure (BGR
    uint8)."""
    epochs = [float(i + 1) for i in range(len(metrics["history"]))]
    panels = loss_panels(metrics)
    with charts.style():
        fig, axes = charts.new_figure(12.6, 4.0, ncols=3)
        for ax, (series, title, hlines, ylabel) in zip(axes[0], panels, strict=True):
            _chart_axes(ax, series, title, hlines, epochs, "epoch", ylabel)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        return charts.bgr(fig)


def _samples(
    model: GoToNet, ds: RunSamples, cfg: TrainSection, cam_wh: tuple[int, int], dev: torch.device
) -> str:
    """Validation samples: the labels (crosshairs), the pixel net's prediction from
    ground-truth depth and from predicted depth (when there is a depth net), and the
    predicted depth."""
    if len(ds) == 0:
        return ""
    model.eval()
    has_depth = cfg.has_depth_net
    rows = []
    picks = np.linspace(0, len(ds) - 1, min(QA_SAMPLES, len(ds))).round().astype(int)
    with torch.no_grad():
        for k in picks:
            raw, item = ds.raw(int(k)), ds[int(k)]
            rgb = as_input(item["rgb"][None], dev)
            cells = [crosshairs(raw["rgb"], raw["goto"], raw["lookat"])]
            tags = ["labels" + (" (blocked)" if raw["blocked"] else "")]
            pred_m = model.predict_depth_m(rgb) if has_depth else None
            if cfg.stages != "depth":
                sources = [("prediction (gt depth)", as_input(item["depth"][None], dev))]
                if pred_m is not None:
                    sources.append(("prediction (predicted depth)", pred_m))
                for tag, src in sources:
                    res = model.pixels_from_depth(src, model.rgb_feature(rgb))
                    out = res.pixels.cpu().numpy().reshape(2, 2)
                    p = from_unit(np.clip(np.nan_to_num(out), -3.0, 3.0), *cam_wh)  # drawable
                    cells.append(crosshairs(raw["rgb"], p[0], p[1]))
                    pb = float(torch.sigmoid(res.blocked_logit)[0])
                    tags.append(f"{tag}, p(blocked) {pb:.2f}")
            if pred_m is not None:
                d = pred_m[0, 0].cpu().numpy()
                big = cv2.resize(d, cells[0].shape[1::-1], interpolation=cv2.INTER_LINEAR)
                cells.append(depth_bgr(big))
                tags.append("predicted depth")
            imgs = "".join(
                f'<figure><img src="{png_uri(c)}" alt="{html.escape(t)}"><figcaption>'
                f"{html.escape(t)}</figcaption></figure>"
                for c, t in zip(cells, tags, strict=True)
            )
            rows.append(f'<div class="row">sample {int(ds.indices[k])}{imgs}</div>')
    return "".join(rows)


def _fmt(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))


def _labels_words(info: dict) -> str:
    """`` Labels: geometric, N counting unseen surface voxels.`` from ``train.json``'s
    ``labels`` (empty for a record written before it)."""
    lab = info.get("labels")
    if not lab:
        return ""
    what = LabelsSection.model_validate({"count": lab["count"]}).counted
    return f" Labels: {html.escape(str(lab['method']))}, N counting unseen {what}."


def write_qa(
    out: Path,
    metrics: dict,
    model: GoToNet,
    val_ds: RunSamples,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
    device: torch.device,
) -> Path:
    """Write ``OUT/qa/loss_curves.png`` and ``OUT/qa/index.html``; returns the page."""
    qa = Path(out) / "qa"
    qa.mkdir(parents=True, exist_ok=True)
    curves = loss_curves(metrics)
    ok, buf = cv2.imencode(".png", curves)
    assert ok
    tmp = qa / ".loss_curves.png.tmp"
    tmp.write_bytes(buf.tobytes())
    tmp.replace(qa / "loss_curves.png")
    rows = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>"
        for k, v in {**metrics["final"], **metrics["baselines"]}.items()
    )
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>datafactory train: {html.escape(str(out))}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} td{{padding:2px 10px}}
.row{{display:flex;gap:8px;align-items:center}} figure{{margin:4px}}</style></head><body>
<h1>Training GoToNet ({html.escape(cfg.size)}, stages {html.escape(cfg.stages)})</h1>
<p>{metrics["epochs_done"]} epochs on {metrics["info"]["train_samples"]} samples of scenes
{metrics["info"]["train_scenes"]}; validation: {metrics["info"]["val_samples"]} samples of
held-out scenes {metrics["info"]["val_scenes"]}.{_labels_words(metrics["info"])} The paper:
{PAPER_RMSE_224PX} px RMSE on 224 x 224.</p>
<h2>Loss curves</h2><img src="{png_uri(curves)}" alt="loss curves">
<h2>Validation (last epoch)</h2><table>{rows}</table>
<h2>Validation samples</h2>{_samples(model, val_ds, cfg, cam_wh, device)}
</body></html>"""
    path = qa / "index.html"
    tmp = qa / ".index.html.tmp"
    tmp.write_text(page)
    tmp.replace(path)
    return path


def write_curve_page(out: Path, curve: dict) -> Path:
    """``OUT/qa/index.html`` of a dataset-size curve (:mod:`datafactory.train.curve`):
    held-out RMSE against the number of training samples at a fixed budget, beside the
    blind baselines and the paper; and ``OUT/qa/size_curve.png``."""
    qa = Path(out) / "qa"
    qa.mkdir(parents=True, exist_ok=True)
    pts = curve["points"]
    b = curve["baselines"]
    chart = line_chart(
        {
            "RMSE, predicted depth": [p["rmse_px_pred_depth"] for p in pts],
            "RMSE, gt depth": [p["rmse_px_gt_depth"] for p in pts],
        },
        "held-out RMSE (camera px) against training samples",
        hlines={"centre": float(b["centre_rmse_px"]), "mean label": float(b["mean_label_rmse_px"])},
        w=560,
        x=[float(p["train_samples"]) for p in pts],
        xlabel="training samples (the same samples seen at every size)",
    )
    ok, buf = cv2.imencode(".png", chart)
    assert ok
    tmp = qa / ".size_curve.png.tmp"
    tmp.write_bytes(buf.tobytes())
    tmp.replace(qa / "size_curve.png")
    cols = (
        [
            "train_samples",
            "samples_seen",
            "train_s",
            *[k for k in pts[0] if "rmse" in k or "blocked" in k or "depth_abs" in k],
        ]
        if pts
        else []
    )
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join(
        "<tr>" + "".join(f"<td>{_fmt(p.get(c))}</td>" for c in cols) + "</tr>" for p in pts
    )
    t = curve["train"]
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>datafactory train: dataset-size curve {html.escape(str(out))}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} td,th{{padding:2px 10px}}</style></head><body>
<h1>Held-out RMSE against the dataset's size</h1>
<p>{html.escape(str(curve["run_dir"]))}: each point trains {html.escape(t["size"])}
(stages {html.escape(t["stages"])}, pixel input {html.escape(t["pixel_input"])}) on that
many samples of the training scenes, {t["epochs"]} epochs of {t["samples_per_epoch"]}
samples (the same budget at every size); validation on {curve["val_samples"]} samples of
the held-out scenes {curve["val_scenes"]}. Blind baselines: the image centre
{b["centre_rmse_px"]:.2f} px, the mean training label {b["mean_label_rmse_px"]:.2f} px.
<code>rmse_224px</code>: the same error in pixels of a 224 x 224 image (the paper: {PAPER_RMSE_224PX} px).</p>
<img src="{png_uri(chart)}" alt="size curve">
<table><tr>{head}</tr>{body}</table>
</body></html>"""
    path = qa / "index.html"
    tmp = qa / ".index.html.tmp"
    tmp.write_text(page)
    tmp.replace(path)
    return path
