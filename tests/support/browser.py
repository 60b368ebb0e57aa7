"""Open a page in headless Chromium (Debian's `chromium` package), read its self-check, screenshot it."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--virtual-time-budget=10000",
]


def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise RuntimeError(
            "headless Chromium is needed for the report test: install Debian's package "
            "(apt-get install chromium); the README's test command does this"
        )
    return path


def check_page(html_path: Path, screenshot: Path, *, width: int = 1280, height: int = 3000) -> dict:
    """Load a local HTML file; return its body data attributes (images, imagesOk, errors, ready)
    and save a PNG screenshot."""
    exe = chromium_path()
    url = Path(html_path).resolve().as_uri()
    with tempfile.TemporaryDirectory() as profile:
        dom = subprocess.run(
            [exe, *FLAGS, f"--user-data-dir={profile}", "--dump-dom", url],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        ).stdout
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run(
            [
                exe,
                *FLAGS,
                f"--user-data-dir={profile}",
                f"--window-size={width},{height}",
                f"--screenshot={Path(screenshot).resolve()}",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
    body = re.search(r"<body([^>]*)>", dom)
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1))) if body else {}
    return attrs


def dump_dom(html_path: Path) -> str:
    """The page's DOM after load (scripts run) as Chromium serialises it."""
    exe = chromium_path()
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [exe, *FLAGS, f"--user-data-dir={profile}", "--dump-dom",
             Path(html_path).resolve().as_uri()],
            capture_output=True, text=True, timeout=120, check=True,
        ).stdout  # fmt: skip


def first_screen(dom: str) -> dict:
    """The report's first screen read from a DOM: ``verdict`` (the section's data-verdict),
    ``word`` (the verdict word shown) and ``rows`` [(report.json key, label, number shown,
    status, status word shown)]."""
    import html

    sec = re.search(r'<section id="summary"[^>]*data-verdict="([^"]*)"[^>]*>(.*?)</section>', dom,
                    flags=re.S)  # fmt: skip
    if sec is None:
        return {}
    word = re.search(r'<span class="word">([^<]*)</span>', sec.group(2))
    rows = re.findall(
        r'<tr data-key="([^"]*)" data-status="([^"]*)"><td>([^<]*)</td><td class="v">([^<]*)'
        r'</td><td class="s-[^"]*">([^<]*)</td>', sec.group(2))  # fmt: skip
    return {
        "verdict": sec.group(1),
        "word": html.unescape(word.group(1)) if word else "",
        "rows": [
            (k, html.unescape(label), html.unescape(text), status, html.unescape(w))
            for k, status, label, text, w in rows
        ],
    }


def shown_matches(text: str, value: float) -> bool:
    """Whether ``text`` (``1.9%``, ``48 deg``, ``0.043 px``) shows ``value`` (a fraction for a
    percentage) rounded to the digits shown."""
    m = re.fullmatch(r"(-?[0-9.]+)\s*(%|deg|px|mm)?", text.strip())
    if m is None:
        return False
    shown, unit = float(m.group(1)), m.group(2)
    decimals = len(m.group(1).partition(".")[2])
    scaled = value * 100 if unit == "%" else value
    return abs(scaled - shown) <= 0.5 * 10.0**-decimals + 1e-12
