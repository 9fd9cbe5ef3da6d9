"""`datafactory report`: a self-contained page that a real headless browser renders, images included."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from datafactory.executor.local import LocalExecutor
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.report import write_report
from datafactory.run import run_audits, run_dataset

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
TINY = {
    "run": {"name": "rep", "seed": 9, "shards": 1, "samples_per_shard": 3},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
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


@pytest.fixture(scope="module")
def reported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    run_audits(out, LocalExecutor(0))
    write_report(out)
    return out


def test_page_is_self_contained(reported: Path):
    page = (reported / "report" / "index.html").read_text()
    imgs = re.findall(r'<img src="([^"]+)"', page)
    assert len(imgs) >= 3 + 4  # 3 mosaics, 4 charts
    assert all(s.startswith("data:image/png;base64,") for s in imgs)
    assert 'src="http' not in page and "<link" not in page
    for heading in ("Samples", "Labels", "Shards", "Density audit", "Visibility audit"):
        assert f"<h2>{heading}" in page
    assert "Non-exposing rate" in page and "0.208 ± 0.104" in page


@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (make system-deps installs it)"
)
def test_renders_in_headless_chromium(reported: Path, tmp_path: Path):
    page = reported / "report" / "index.html"
    n_img = len(re.findall(r"<img ", page.read_text()))
    base = [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}"]
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*base, f"--screenshot={shot}", "--window-size=1200,2000", page.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    assert shot.is_file() and shot.stat().st_size > 10_000
    dom = subprocess.run(
        [*base, "--dump-dom", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    # the page's onload script sets the title to the number of images that decoded
    assert re.search(r"<title>(\d+)</title>", dom).group(1) == str(n_img)
