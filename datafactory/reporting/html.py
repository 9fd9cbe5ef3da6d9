"""A self-contained QA page and its parts: images embedded as base64 PNG, tables.

Nothing is fetched when a page opens (no scripts, no links, no fonts from elsewhere), so
a page copied off a cluster opens as it was written.
"""

from __future__ import annotations

import base64
import html

import cv2
import numpy as np

CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px; color: #222; max-width: 1180px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ddd; }
img { margin: 4px; vertical-align: top; max-width: 100%; }
table { border-collapse: collapse; margin: 8px 0; }
td, th { border: 1px solid #ccc; padding: 3px 9px; text-align: right; }
th { background: #f2f2f2; } td:first-child { text-align: left; }
table.text td, table.text th { text-align: left; vertical-align: top; }
figure { display: inline-block; margin: 4px; vertical-align: top; }
figcaption { font-size: 12px; color: #444; max-width: 420px; }
"""


def png_uri(bgr: np.ndarray) -> str:
    """A ``data:`` URI of ``bgr`` ((H, W, 3) uint8, OpenCV's channel order) as PNG."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    assert ok
    return png_bytes_uri(buf.tobytes())


def png_bytes_uri(png: bytes) -> str:
    """A ``data:`` URI of PNG bytes (a matplotlib figure's, :func:`.charts.png_bytes`)."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def img(src: np.ndarray | bytes, alt: str) -> str:
    """An ``<img>`` of a BGR array or of PNG bytes; ``alt`` is also its tooltip."""
    uri = png_bytes_uri(src) if isinstance(src, bytes) else png_uri(src)
    a = html.escape(alt)
    return f'<img src="{uri}" alt="{a}" title="{a}">'


def figure(src: np.ndarray | bytes, caption: str, alt: str | None = None) -> str:
    """An image with its caption under it."""
    return (
        f"<figure>{img(src, alt or caption)}<figcaption>{html.escape(caption)}</figcaption>"
        "</figure>"
    )


def table(rows: list[list], head: list[str], raw: bool = False, cls: str = "") -> str:
    """An HTML table; cells are escaped unless ``raw`` (cells that are HTML already);
    ``cls``: its class (``"text"``: every cell left-aligned)."""

    def cell(c: object) -> str:
        return str(c) if raw else html.escape(str(c))

    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{cell(c)}</td>" for c in r) + "</tr>" for r in rows)
    c = f' class="{html.escape(cls)}"' if cls else ""
    return f"<table{c}><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def html_page(body: list[str], what: str, extra_css: str = "", title: str | None = None) -> str:
    """A self-contained QA page: the house style, ``body``'s HTML, a footer naming ``what``
    made it. ``title`` is the browser tab's (``what`` when not given)."""
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{html.escape(title or what)}</title>
<style>{CSS}{extra_css}
</style></head>
<body>
{"".join(body)}
<p><small>{html.escape(what)}; charts drawn with matplotlib, embedded as PNG.</small></p>
</body></html>
"""
