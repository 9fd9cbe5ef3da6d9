"""The QA pages' charts, drawn with matplotlib's Agg canvas (no pyplot, no display, no
global state changed: the house style applies inside :func:`style` only).

A page builds a :class:`~matplotlib.figure.Figure` with :func:`new_figure` inside
``with style():``, draws on its axes with the helpers here (a depth image with its colour
bar, a heat map that keeps some points apart, a histogram whose count axis turns
logarithmic when the counts span decades, a scale bar in metres), and embeds
:func:`png_bytes` with :func:`datafactory.reporting.html.img`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, cast

import matplotlib as mpl
import numpy as np
from cycler import cycler
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Colormap
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

DPI = 100
GOTO = "#3cdc3c"  # green, as images.GOTO_BGR
LOOKAT = "#00aaff"  # azure, as images.LOOKAT_BGR; both far from the red paint
APART = "#ff2d95"  # points kept apart from a heat map (non-exposing samples)
CYCLE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]
RC: dict[str, Any] = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.prop_cycle": cycler(color=CYCLE),
    "figure.dpi": DPI,
    "savefig.dpi": DPI,
    "image.interpolation": "nearest",
}
DECADES_FOR_LOG = 2.0
"""A count axis is logarithmic when its non-zero counts span at least this many decades."""


@contextmanager
def style() -> Iterator[None]:
    """The house style, for the figures made and saved inside the block."""
    with mpl.rc_context(cast(Any, RC)):
        yield


def new_figure(
    w_in: float, h_in: float, nrows: int = 1, ncols: int = 1, **subplots: Any
) -> tuple[Figure, np.ndarray]:
    """A figure of ``w_in`` x ``h_in`` inches (100 px each) on an Agg canvas, laid out by
    matplotlib's constrained layout, and its (nrows, ncols) array of axes (``subplots`` as
    for :meth:`Figure.subplots`)."""
    fig = Figure(figsize=(w_in, h_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **subplots)
    return fig, axes


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, facecolor="white")
    return buf.getvalue()


def bgr(fig: Figure) -> np.ndarray:
    """The figure as an (H, W, 3) uint8 BGR array (for writers that take OpenCV images)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., 2::-1])


def image_axes(ax: Axes, title: str = "") -> None:
    """An axes that shows a picture: no ticks, no grid, a title."""
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)
    for s in ax.spines.values():
        s.set_visible(True)
        s.set_color("#999")
    if title:
        ax.set_title(title)


def nice_length(span: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) near a fifth of ``span``."""
    target = max(span, 1e-9) / 5
    p = 10.0 ** math.floor(math.log10(target))
    return float(min((1, 2, 5, 10), key=lambda m: abs(m * p - target)) * p)


def scale_bar(ax: Axes, span_m: float, loc: str = "lower right") -> None:
    """A scale bar on an axes whose data units are metres (a round length near a fifth of
    ``span_m``)."""
    length = nice_length(span_m)
    label = f"{length:g} m" if length >= 1 else f"{100 * length:g} cm"
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            length,
            label,
            loc,
            pad=0.4,
            borderpad=0.5,
            sep=3,
            frameon=True,
            size_vertical=span_m / 150,
            color="black",
            fontproperties={"size": 8},
        )
    )


def depth_image(fig: Figure, ax: Axes, depth_m: np.ndarray, title: str = "depth") -> None:
    """``depth_m`` ((H, W) metres along the ray, 0 = no hit) in turbo from 0 to its
    maximum with a colour bar in metres; misses black (named in the colour bar's label)."""
    d = np.asarray(depth_m, np.float64)
    top = float(d.max()) if d.max() > 0 else 1.0
    cmap = mpl.colormaps["turbo"].with_extremes(bad="black")
    im = ax.imshow(np.ma.masked_less_equal(d, 0), cmap=cmap, vmin=0.0, vmax=top)
    image_axes(ax, title)
    misses = " (black: no hit)" if bool((d <= 0).any()) else ""
    fig.colorbar(im, ax=ax, shrink=0.85, label=f"metres along the ray{misses}")


def heatmap(
    fig: Figure,
    ax: Axes,
    points: np.ndarray,
    width: int,
    height: int,
    title: str,
    apart: np.ndarray | None = None,
    apart_label: str = "",
    bins: int = 16,
    colour: str = "white",
) -> None:
    """Where ``points`` ((N, 2) x, y pixels) fall in a ``width`` x ``height`` image: a 2D
    histogram (viridis, a colour bar of points per bin), image axes in pixels (y down).
    ``apart`` ((M, 2) points) are drawn over it as markers, not counted in it."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(1)]
    by = max(1, round(bins * height / width))
    hist, xe, ye = np.histogram2d(
        p[:, 0], p[:, 1], bins=(bins, by), range=((-0.5, width - 0.5), (-0.5, height - 0.5))
    )
    mesh = ax.pcolormesh(xe, ye, hist.T, cmap="viridis", vmin=0, shading="flat")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)  # image rows go down
    ax.set_aspect("equal")
    ax.grid(False)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    ax.set_title(title)
    cb = fig.colorbar(mesh, ax=ax, shrink=0.85, label="samples per bin")
    cb.locator = MaxNLocator(integer=True)
    cb.update_ticks()
    if apart is not None and len(apart):
        a = np.asarray(apart, np.float64).reshape(-1, 2)
        ax.scatter(
            a[:, 0], a[:, 1], s=28, marker="x", color=APART, linewidths=1.5, label=apart_label
        )
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)


def log_if_spans_decades(ax: Axes, counts: np.ndarray, axis: str = "y") -> bool:
    """Make ``axis`` logarithmic when the non-zero ``counts`` span
    :data:`DECADES_FOR_LOG` decades or more; returns whether it did."""
    nz = np.asarray(counts, np.float64)
    nz = nz[nz > 0]
    if nz.size and np.log10(nz.max() / nz.min()) >= DECADES_FOR_LOG:
        (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
        return True
    return False


def histogram(
    ax: Axes,
    values: np.ndarray,
    bins: int,
    value_range: tuple[float, float],
    xlabel: str,
    ylabel: str,
    title: str,
    vline: float | None = None,
    vline_label: str = "",
    log: bool | None = None,
) -> None:
    """A histogram of the finite ``values``, an optional vertical marker (named in the
    legend); the count axis is logarithmic when ``log``, or, when ``log`` is None, when the
    counts span decades."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    counts, edges = np.histogram(v, bins=bins, range=value_range)
    ax.stairs(counts, edges, fill=True, color=CYCLE[0], alpha=0.85, label=f"{v.size:,} values")
    if log or (log is None and log_if_spans_decades(ax, counts)):
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.8)
    ax.set_xlim(*value_range)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel + (" (log scale)" if ax.get_yscale() == "log" else ""))
    ax.set_title(title)
    if vline is not None:
        ax.axvline(vline, color="#d62728", linewidth=1.8, label=vline_label or f"{vline:g}")
    ax.legend(loc="upper right")


def lines(
    ax: Axes,
    series: Mapping[str, Sequence[float | None]],
    x: Sequence[float] | None = None,
    hlines: Mapping[str, float] | None = None,
    colours: Mapping[str, str] | None = None,
) -> None:
    """One line (with point markers) per series against ``x`` (1..n when not given); None
    and non-finite values are gaps. ``hlines`` are dashed reference lines, named in the
    legend."""
    for k, (name, s) in enumerate(series.items()):
        y = np.array([np.nan if v is None else float(v) for v in s], np.float64)
        xs = np.arange(1, len(y) + 1) if x is None else np.asarray(x, np.float64)[: len(y)]
        col = (colours or {}).get(name, CYCLE[k % len(CYCLE)])
        ax.plot(xs, y, marker="o", markersize=3.5, linewidth=1.8, color=col, label=name)
    for k, (name, v) in enumerate((hlines or {}).items()):
        ax.axhline(
            float(v),
            color=("#555", "#999", "#bbb")[k % 3],
            linestyle=("--", ":", "-.")[k % 3],
            linewidth=1.3,
            label=f"{name} ({float(v):.3g})",
        )


def categorical_cmap(colours: Sequence[str]) -> Colormap:
    """A colour map of a few categories (index i = ``colours[i]``)."""
    from matplotlib.colors import ListedColormap

    return ListedColormap(list(colours))
