"""`datafactory report`: a self-contained page that a real headless browser renders, images
included; the charts' helpers (log axes, scale bars, walls on a plan, samples of every scene)."""

from __future__ import annotations

import base64
import html
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import box_room

from datafactory.executor.local import LocalExecutor
from datafactory.io.schema import SCHEMA
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.report import pick_samples, wall_segments, write_report
from datafactory.reporting import charts
from datafactory.run import run_audits, run_dataset

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
TINY = {
    "run": {"name": "rep", "seed": 9, "shards": 2, "samples_per_shard": 2},
    "scenes": {"count": 2, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 2},
}
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
PROBE = (
    "<script>addEventListener('load', () => { document.title = 'decoded ' + "
    "Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0).length; });"
    "</script>"
)
"""Added to a copy of the page by the browser test only: the page itself has no script."""


@pytest.fixture(scope="module")
def reported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    run_audits(out, LocalExecutor(0))
    write_report(out)
    return out


def _pngs(page: str) -> list[np.ndarray]:
    uris = re.findall(r'<img src="([^"]+)"', page)
    assert all(s.startswith("data:image/png;base64,") for s in uris)
    return [
        cv2.imdecode(
            np.frombuffer(base64.b64decode(s.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR
        )
        for s in uris
    ]


def test_page_is_self_contained(reported: Path):
    page = (reported / "report" / "index.html").read_text()
    imgs = _pngs(page)
    # 4 mosaics (both scenes), the heat maps, the histograms, 2 scene plans
    assert len(imgs) == 4 + 1 + 1 + 2
    assert all(im is not None and im.shape[0] > 100 and im.shape[1] > 100 for im in imgs)
    assert 'src="http' not in page and "<link" not in page and "<script" not in page
    assert "<title>datafactory report: rep</title>" in page  # the tab's title is the page's
    for heading in ("Arrays", "Samples", "Labels", "Shards", "Scenes", "Density audit"):
        assert f"<h2>{heading}" in page
    assert "Non-exposing rate" in page and "0.208 ± 0.104" in page
    assert "scene 0, shard 0" in page and "scene 1, shard 1" in page  # every scene's sample


def test_the_arrays_table_is_the_schema(reported: Path):
    page = (reported / "report" / "index.html").read_text()
    table = page.split("<h2>Arrays</h2>", 1)[1].split("</table>", 1)[0]
    rows = re.findall(r"<tr><td><code>(\w+)</code></td>(.*?)</tr>", table)
    assert [r[0] for r in rows][:3] == ["rgb", "depth", "pose"]
    for name, cells in rows:
        sp = SCHEMA[name]
        tds = re.findall(r"<td>(.*?)</td>", cells)
        assert tds[0] == html.escape(sp.shape_text()) and tds[2] == sp.dtype
        assert tds[3] == (sp.units or "") and html.escape(sp.long_name) in tds[5]
    assert dict((n, re.findall(r"<td>(.*?)</td>", c)[1]) for n, c in rows)["depth"] == (
        "(4, 48, 64)"
    )


@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (make system-deps installs it)"
)
def test_renders_in_headless_chromium(reported: Path, tmp_path: Path):
    page = (reported / "report" / "index.html").read_text()
    n_img = len(re.findall(r"<img ", page))
    probed = tmp_path / "probed.html"  # the same page, and a script that counts decoded images
    probed.write_text(page.replace("</body>", PROBE + "</body>"))
    base = [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}"]
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*base, f"--screenshot={shot}", "--window-size=1400,2400", probed.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    assert shot.is_file() and shot.stat().st_size > 10_000
    dom = subprocess.run(
        [*base, "--dump-dom", probed.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    assert re.search(r"<title>decoded (\d+)</title>", dom).group(1) == str(n_img)


def test_samples_come_from_every_scene():
    ids = np.repeat([3, 0, 1, 2], 12)
    picks = pick_samples(ids)
    assert sorted({int(ids[i]) for i in picks}) == [0, 1, 2, 3] and len(picks) == 4
    assert pick_samples(np.zeros(3)) == [0, 1, 2]  # one scene: spread over the run
    many = pick_samples(np.arange(40), most_scenes=8)
    assert len(many) == 8 and many[0] == 0 and many[-1] == 39
    assert pick_samples(np.zeros(0)) == []


def test_plan_walls_are_where_the_mesh_crosses_the_cut():
    room = box_room((6.0, 4.0, 3.0))
    seg = wall_segments(room.vertices, room.faces, 1.5)
    assert len(seg) >= 4
    pts = seg.reshape(-1, 2)
    on_wall = np.isclose(pts[:, 0], 0) | np.isclose(pts[:, 0], 6) | np.isclose(pts[:, 1], 0)
    assert np.all(on_wall | np.isclose(pts[:, 1], 4))
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum()
    assert length == pytest.approx(2 * (6 + 4))  # the perimeter, once


def test_count_axes_turn_logarithmic_across_decades():
    with charts.style():
        fig, axes = charts.new_figure(4, 3, ncols=2)
        assert charts.log_if_spans_decades(axes[0, 0], np.array([1, 5, 4000, 0]))
        assert axes[0, 0].get_yscale() == "log"
        assert not charts.log_if_spans_decades(axes[0, 1], np.array([3, 10, 40]))
        assert axes[0, 1].get_yscale() == "linear"
        png = charts.png_bytes(fig)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("span", "bar"), [(10.5, 2.0), (12.0, 2.0), (3.0, 0.5), (0.7, 0.1), (40.0, 10.0)]
)
def test_scale_bars_are_round_lengths(span, bar):
    assert charts.nice_length(span) == pytest.approx(bar)
