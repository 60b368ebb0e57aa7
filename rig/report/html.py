"""A self-contained HTML page: images embedded as base64 PNG, no external resources.

The page carries a tiny self-check script: after load it counts the embedded images that decoded
(naturalWidth > 0) and records any script error, writing both into ``<body data-...>`` so a
headless browser (``chromium --dump-dom``) can verify the page without a test framework.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rig.pipeline.verdict import STATUS_WORDS


@dataclass(frozen=True)
class Figure:
    """One embedded PNG with a caption and the numbers it shows."""

    title: str
    png: bytes
    caption: str = ""
    numbers: Sequence[tuple[str, str]] = ()


@dataclass(frozen=True)
class Section:
    title: str
    text: str = ""
    figures: Sequence[Figure] = ()
    table: Sequence[tuple[str, str]] = ()
    status: str = "ok"  # "ok", "warn", "bad" or "missing"


@dataclass(frozen=True)
class Measure:
    """One number behind the verdict: its label (words and unit), the text shown, its status,
    the report.json key it comes from and what ok / warn mean."""

    label: str
    text: str
    status: str
    key: str = ""
    rule: str = ""


@dataclass(frozen=True)
class Summary:
    """The first screen: one verdict, the numbers behind it, what to do next, one figure."""

    status: str  # "ok", "warn" or "bad"
    headline: str
    measures: Sequence[Measure] = ()
    actions: Sequence[str] = ()
    figure: Figure | None = None


@dataclass(frozen=True)
class Page:
    title: str
    subtitle: str = ""
    sections: Sequence[Section] = field(default_factory=tuple)
    summary: Summary | None = None


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;color:#1d232a;background:#f6f7f9}
header{background:#1d232a;color:#fff;padding:18px 28px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;color:#b9c2cc;font-size:13px}
main{max-width:1180px;margin:0 auto;padding:12px 24px 48px}
section{background:#fff;border-radius:8px;margin:18px 0;padding:14px 20px;box-shadow:0 1px 2px rgba(0,0,0,.08)}
section h2{font-size:17px;margin:4px 0 10px}section.warn h2:after{content:"  check";color:#b26b00;font-size:12px}
section.missing h2:after{content:"  not available";color:#a33;font-size:12px}
section.bad h2:after{content:"  poor";color:#c21;font-size:12px;font-weight:bold}
.figs{display:flex;flex-wrap:wrap;gap:14px}figure{margin:0;flex:1 1 340px;max-width:100%}
figure img{max-width:100%;border:1px solid #e3e6ea;border-radius:4px;background:#fafafa}
figcaption{font-size:12.5px;color:#46505a;margin-top:4px}
table{border-collapse:collapse;font-size:13px;margin:6px 0}td{padding:2px 14px 2px 0;vertical-align:top}
td:first-child{color:#46505a}td:last-child{font-variant-numeric:tabular-nums}
nav a{color:#b9c2cc;margin-right:12px;font-size:12.5px;text-decoration:none}
section.summary{border-left:8px solid #2a8a3e}section.summary.warn{border-left-color:#d08a00}
section.summary.bad{border-left-color:#c21}section.summary h2:after{content:none}
.verdict{font-size:24px;font-weight:700;margin:2px 0 6px}.verdict .word{text-transform:uppercase}
.summary.ok .word{color:#2a8a3e}.summary.warn .word{color:#b26b00}.summary.bad .word{color:#c21}
table.measures td{padding:3px 16px 3px 0}table.measures td.v{font-weight:700;font-size:15px;white-space:nowrap}
td.s-ok{color:#2a8a3e}td.s-warn{color:#b26b00}td.s-bad{color:#c21}td.s-missing{color:#a33}
ol.actions{margin:6px 0 10px 0;padding-left:22px;font-size:14px}
.summary figure{flex:1 1 100%}
"""

_CHECK = """
window.addEventListener('error',function(e){document.body.dataset.errors=(+document.body.dataset.errors||0)+1;});
window.addEventListener('load',function(){var im=document.images,ok=0;
for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)ok++;}
document.body.dataset.images=im.length;document.body.dataset.imagesOk=ok;
document.body.dataset.errors=document.body.dataset.errors||0;document.body.dataset.ready=1;});
"""


def png_data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _table(rows: Iterable[tuple[str, str]]) -> str:
    rows = list(rows)
    if not rows:
        return ""
    body = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _summary_html(s: Summary) -> str:
    """The first screen: ``data-verdict`` on the section, ``data-key`` on every number's row
    (the report.json key it shows) so a script can check the page against the numbers."""
    parts = [
        f"<section id='summary' class='summary {html.escape(s.status)}' "
        f"data-verdict='{html.escape(s.status)}'><h2>Verdict</h2>",
        f"<p class='verdict'><span class='word'>{html.escape(STATUS_WORDS[s.status])}</span>: "
        f"{html.escape(s.headline)}</p>",
        "<table class='measures'>",
    ]
    for m in s.measures:
        parts.append(
            f"<tr data-key='{html.escape(m.key)}' data-status='{html.escape(m.status)}'>"
            f"<td>{html.escape(m.label)}</td><td class='v'>{html.escape(m.text)}</td>"
            f"<td class='s-{html.escape(m.status)}'>{html.escape(STATUS_WORDS[m.status])}</td>"
            f"<td>{html.escape(m.rule)}</td></tr>"
        )
    parts.append("</table>")
    if s.actions:
        parts.append("<b>Next</b><ol class='actions'>")
        parts += [f"<li>{html.escape(a)}</li>" for a in s.actions]
        parts.append("</ol>")
    if s.figure is not None:
        f = s.figure
        parts.append(
            f"<div class='figs'><figure><img alt='{html.escape(f.title)}' "
            f"src='{png_data_uri(f.png)}'><figcaption><b>{html.escape(f.title)}</b> "
            f"{html.escape(f.caption)}{_table(f.numbers)}</figcaption></figure></div>"
        )
    parts.append("</section>")
    return "".join(parts)


def render_page(page: Page) -> str:
    """The HTML text of a page (UTF-8, self-contained); the summary, when there is one, first."""
    nav = "".join(
        f'<a href="#s{i}">{html.escape(s.title)}</a>' for i, s in enumerate(page.sections)
    )
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(page.title)}</title><style>{_CSS}</style>",
        f"<script>{_CHECK}</script></head><body data-errors='0'>",
        f"<header><h1>{html.escape(page.title)}</h1><p>{html.escape(page.subtitle)}</p>",
        f"<nav>{nav}</nav></header><main>",
    ]
    if page.summary is not None:
        parts.append(_summary_html(page.summary))
    for i, s in enumerate(page.sections):
        parts.append(
            f"<section id='s{i}' class='{html.escape(s.status)}'><h2>{html.escape(s.title)}</h2>"
        )
        if s.text:
            parts.append(f"<p>{html.escape(s.text)}</p>")
        parts.append(_table(s.table))
        if s.figures:
            parts.append("<div class='figs'>")
            for f in s.figures:
                parts.append(
                    f"<figure><img alt='{html.escape(f.title)}' src='{png_data_uri(f.png)}'>"
                    f"<figcaption><b>{html.escape(f.title)}</b> {html.escape(f.caption)}"
                    f"{_table(f.numbers)}</figcaption></figure>"
                )
            parts.append("</div>")
        parts.append("</section>")
    parts.append("</main></body></html>")
    return "".join(parts)


def figure_png(fig) -> bytes:
    """PNG bytes of a matplotlib figure (closed afterwards)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def tonemap(image: np.ndarray, *, exposure: float | None = None) -> np.ndarray:
    """Linear radiance (H, W, 3) to display sRGB uint8: scaled so the 99th percentile of the
    non-zero pixels maps to 0.9 unless ``exposure`` is given, then the sRGB transfer curve."""
    img = np.nan_to_num(np.asarray(image, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    if exposure is None:
        nz = img[img > 0]
        exposure = 0.9 / np.percentile(nz, 99) if nz.size else 1.0
    x = np.clip(img * exposure, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def image_png(image: np.ndarray, *, exposure: float | None = None) -> bytes:
    """PNG bytes of a linear radiance image (tone-mapped) or of a uint8 image as is."""
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = tonemap(arr, exposure=exposure)
    if arr.ndim == 3:
        arr = arr[..., ::-1]  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", arr)
    if not ok:  # pragma: no cover - cv2 only fails on impossible shapes
        raise ValueError(f"cannot encode an image of shape {arr.shape} as PNG")
    return buf.tobytes()


__all__ = [
    "STATUS_WORDS",
    "Figure",
    "Measure",
    "Page",
    "Section",
    "Summary",
    "figure_png",
    "image_png",
    "png_data_uri",
    "render_page",
    "tonemap",
]
