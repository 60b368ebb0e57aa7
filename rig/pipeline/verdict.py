"""The rules a fit is judged by, in one place: `rig report`'s first screen (rig.report.summary)
and `rig reconstruct --video`, which has no report, use the same thresholds and words.

- the fit residual: the frames against the fit under their own lighting, per-frame median
  relative RMSE (good <= 3%, check <= 10%, else poor);
- novel lighting: against the true material, unscaled, the worst of the maps (the same bounds).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from reconstruct.brdf import make_brdf
from reconstruct.metrics import novel_lighting_error
from sim.environments import make_environment

#: the maps a fit is rendered and judged under (the report's, everywhere)
VERDICT_ENVIRONMENTS = ("sunny", "sunset", "studio")
FIT_OK, FIT_WARN = 0.03, 0.10
NOVEL_OK, NOVEL_WARN = 0.03, 0.10
#: the word a reader sees for each status
STATUS_WORDS = {"ok": "good", "warn": "check", "bad": "poor", "missing": "not available"}
_RANK = {"ok": 0, "warn": 1, "bad": 2}


def grade(value: float, ok: float, warn: float) -> str:
    """ "ok" at most ``ok``, "warn" at most ``warn``, else "bad"."""
    return "ok" if value <= ok else ("warn" if value <= warn else "bad")


def worst(statuses: Sequence[str]) -> str:
    """The worst of "ok", "warn", "bad" ("ok" for none)."""
    return max(statuses, key=lambda s: _RANK.get(s, 0), default="ok")


def truth_errors(brdf, truth_path: Path, environments: Sequence[str], *, size: int = 48,
                 env_height: int = 32) -> dict[str, float] | None:  # fmt: skip
    """{map: relative RMSE of ``brdf`` against the true material of a simulator's
    ``truth/scene.json``, unscaled, in the truth's colour space}; None without that file."""
    if not Path(truth_path).is_file():
        return None
    obj = json.loads(Path(truth_path).read_text("utf-8")).get("object", {})
    mat = dict(obj.get("material", {}))
    if not mat:
        return None
    truth = make_brdf(mat.pop("model"), **mat)
    space = obj.get("colour_space", "linear-sRGB")
    return {name: novel_lighting_error(brdf, truth, make_environment(name, height=env_height,
                                                                     seed=0),
                                       size=size, space=space).rel_rmse
            for name in environments}  # fmt: skip


def fit_verdict(frame_median: float, novel: dict[str, float] | None = None) -> tuple[str, str]:
    """(status, one line) for a fit without a report: its frames' per-frame median relative
    RMSE and, when the true material is known, its unscaled error under each map."""
    fit = grade(frame_median, FIT_OK, FIT_WARN)
    parts = [f"frames vs the fit, per-frame median relative RMSE {frame_median:.1%}, "
             f"{STATUS_WORDS[fit]} (good <= {FIT_OK:.0%}, check <= {FIT_WARN:.0%})"]  # fmt: skip
    statuses = [fit]
    if novel:
        env = max(novel, key=novel.get)
        status = grade(novel[env], NOVEL_OK, NOVEL_WARN)
        statuses.append(status)
        each = ", ".join(f"'{k}' {v:.1%}" for k, v in novel.items())
        parts.append(f"other lighting vs the true material, unscaled, worst of the maps "
                     f"{novel[env]:.1%} ({each}), {STATUS_WORDS[status]} (good <= "
                     f"{NOVEL_OK:.0%}, check <= {NOVEL_WARN:.0%})")  # fmt: skip
    else:
        parts.append("no true material to judge other lighting by")
    status = worst(statuses)
    return status, f"Verdict: {STATUS_WORDS[status]}: " + "; ".join(parts) + "."


__all__ = ["FIT_OK", "FIT_WARN", "NOVEL_OK", "NOVEL_WARN", "STATUS_WORDS", "VERDICT_ENVIRONMENTS",
           "fit_verdict", "grade", "truth_errors", "worst"]  # fmt: skip
