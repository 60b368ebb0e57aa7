"""Regenerate the screenshot of docs/getting-started.md: the report's first screen of the
simulated session of `rig run --sim --session s1`, as a 1280 x 800 browser window shows it.

    python docs/screenshots.py                      # a fresh simulated session (~2-5 min)
    python docs/screenshots.py --sessions-dir DIR --session s1   # an existing session

Run from the repository root; needs headless Chromium (Debian's `chromium` package), as the
report's browser test does. Writes docs/images/report-first-screen.png.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig.report.html import render_page  # noqa: E402
from rig.report.session_report import build_report  # noqa: E402
from tests.support.browser import check_page  # noqa: E402

OUT = ROOT / "docs" / "images"
#: the browser window of the first screen (a laptop's)
WINDOW = (1280, 800)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sessions-dir", type=Path, help="folder of an existing session")
    p.add_argument("--session", default="s1")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        sessions = args.sessions_dir
        if sessions is None:
            subprocess.run([sys.executable, "-m", "rig", "run", "--sim", "--session", args.session,
                            "--sessions-dir", str(Path(tmp) / "sessions"), "--progress", "none"],
                           check=True, cwd=tmp)  # fmt: skip
            sessions = Path(tmp) / "sessions"
        # from the folder that holds the sessions, as `rig run` runs it: hints as the user sees them
        here = Path.cwd()
        os.chdir(sessions.resolve().parent)
        try:
            page, _ = build_report(Path(sessions.resolve().name) / args.session)
        finally:
            os.chdir(here)
        html_path = Path(tmp) / "report.html"
        html_path.write_text(render_page(page), "utf-8")
        OUT.mkdir(parents=True, exist_ok=True)
        shot = OUT / "report-first-screen.png"
        attrs = check_page(html_path, shot, width=WINDOW[0], height=WINDOW[1])
        if attrs.get("errors") != "0" or attrs.get("images") != attrs.get("images-ok"):
            raise SystemExit(f"the page did not render cleanly in Chromium: {attrs}")
        img = cv2.imread(str(shot))
        print(f"wrote {shot} ({img.shape[1]} x {img.shape[0]}); verdict: {page.summary.status}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
