"""`rig report --session s1`: a self-contained HTML page (or a PNG contact sheet) of a session."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rig.commands import sessions_dir
from rig.progress import add_progress_option, progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="an HTML report (or PNG contact sheet) of a session")
    p.add_argument("--session", required=True, help="session name (a folder in --sessions-dir)")
    p.add_argument(
        "--sessions-dir",
        help="folder holding the sessions (default: $RIG_SESSIONS_DIR or ./sessions)",
    )
    p.add_argument("--brdf", help="BRDF file to report on (default: the newest reconstruct/*.npz)")
    p.add_argument("--format", choices=("html", "png"), default="html",
                   help="an HTML page (default) or a PNG contact sheet")  # fmt: skip
    p.add_argument("--out", help="output file (default: <session>/reconstruct/report.html|png)")
    add_progress_option(p)
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from rig.report.contact_sheet import contact_sheet
    from rig.report.html import image_png, render_page
    from rig.report.session_report import build_report

    root = sessions_dir(args) / args.session
    bar = progress_bar(mode=args.progress, desc="report", unit="step", leave=False)

    def progress(stage: str) -> None:
        bar.set_postfix_str(stage)
        bar.update(1)

    page, numbers = build_report(root, Path(args.brdf) if args.brdf else None, progress)
    bar.close()
    out_dir = root / "reconstruct"
    out_dir.mkdir(parents=True, exist_ok=True)
    out = Path(args.out) if args.out else out_dir / f"report.{args.format}"
    tmp = out.with_name(out.name + ".part")
    if args.format == "html":
        tmp.write_text(render_page(page), "utf-8")
    else:
        tmp.write_bytes(image_png(contact_sheet(page)))
    tmp.replace(out)
    numbers_path = out.with_suffix(".json")
    numbers_path.write_text(json.dumps(numbers, indent=1, sort_keys=True), "utf-8")
    n_fig = sum(len(s.figures) for s in page.sections)
    missing = [s.title for s in page.sections if s.status == "missing"]
    print(f"wrote {out} ({n_fig} figures, {len(page.sections)} sections) and {numbers_path.name}")
    if missing:
        print("not available: " + "; ".join(missing))
    return 0
