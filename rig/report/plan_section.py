"""The report's plan-check section: what `rig plan check` predicted from the session's plan and
bench (its coverage of theta_h x theta_d, the predicted novel-lighting error of the reference
materials) beside the novel-lighting errors measured on this session's fit."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from capture.plan import plan_from_toml
from rig.config import load_config, parse_config
from rig.errors import RigError
from rig.pipeline.plancheck import quick_check
from rig.report.html import Figure, Section, figure_png

TITLE = "Plan coverage and predicted errors"


def plan_section(root: Path, numbers: dict) -> Section:
    """Section for the session at ``root`` (its session.json: plan TOML and bench config);
    adds ``plan.*`` entries to ``numbers``."""
    try:
        info = json.loads((Path(root) / "session.json").read_text("utf-8"))
        plan = plan_from_toml(info.get("plan_toml") or "", where="session plan")
        text = info.get("config_toml") or ""
        config = parse_config(tomllib.loads(text), "session config") if text else load_config()
        check = quick_check(plan, config)
    except (OSError, ValueError, RigError) as exc:
        return Section(TITLE, f"no plan check: {exc}", status="missing")
    cov = check.coverage
    numbers["plan.theta_d_max_deg"] = cov.theta_d_max_deg
    rows = [
        ("theta_d observed up to", f"{cov.theta_d_max_deg:.0f} deg"),
        ("observed light at theta_d > 45 deg", f"{cov.fraction_above(45.0):.1%}"),
    ]
    for m, errs in check.prediction.errors.items():
        for e, v in errs.items():
            numbers[f"plan.predicted.{m}.{e}"] = v
            rows.append((f"predicted: {m} under {e}", f"{v:.1%}"))
    measured = {k: v for k, v in numbers.items() if k.endswith(".rel_rmse_vs_truth")}
    for k, v in measured.items():
        rows.append(
            (f"measured: this fit under {k.split('.')[1]} (vs the true material)", f"{v:.1%}")
        )
    text = (
        "`rig plan check` on the session's plan and bench, before capture: the light its "
        "frames observe per (theta_h, theta_d) and the predicted novel-lighting error of the "
        "reference materials; beside them the measured errors of this fit (section above)."
    )
    text += "".join(f" WARNING: {w}." for w in check.warnings)
    fig = Figure("coverage", _coverage_png(cov), "observed light (log) per theta_h x theta_d")
    return Section(TITLE, text, [fig], rows, status="warn" if check.warnings else "ok")


def _coverage_png(cov) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = cov.theta_h_theta_d()
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    im = ax.imshow(
        np.log10(h.T + h.max() * 1e-6),
        origin="lower",
        aspect="auto",
        extent=(0, 90, 0, 90),
        cmap="viridis",
    )
    ax.set_xlabel("theta_h (deg)")
    ax.set_ylabel("theta_d (deg)")
    ax.axhline(cov.theta_d_max_deg, color="w", lw=0.8, ls="--")
    fig.colorbar(im, ax=ax, fraction=0.046, label="log10 light")
    return figure_png(fig)
