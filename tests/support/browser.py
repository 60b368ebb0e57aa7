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
