"""The report's first screen: is the material good, and what to do next.

One verdict, the worst of three numbers (each with its own rule):

- fit residual: the per-frame median relative RMSE of the measured frames against the fit
  under their own lighting (the fit's noise-weighted residual when no frame could be re-rendered);
- held-out / novel error: the fit against the simulator's true material under the report's
  maps, unscaled (the per-channel factor is a diagnostic, not part of it); without ground truth
  the held-out lights of `rig validate`, else the plan check's prediction for the reference
  materials, said as such;
- coverage: the largest difference angle theta_d the capture observes, against the angle where a
  Fresnel rise toward grazing starts.

A fit that is not physically plausible is poor whatever the numbers. The verdicts go into the
report's numbers (``verdict.*``) and so into report.json.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rig.pipeline.verdict import FIT_OK, FIT_WARN, NOVEL_OK, NOVEL_WARN, grade, worst
from rig.report.html import Measure, Section, Summary


def _fit_measure(numbers: dict) -> Measure | None:
    if "fit.frame_rel_rmse_median" in numbers:
        v = numbers["fit.frame_rel_rmse_median"]
        return Measure("fit residual: measured frames vs the fit under their own lighting "
                       "(relative RMSE, per-frame median)", f"{v:.1%}",
                       grade(v, FIT_OK, FIT_WARN), "fit.frame_rel_rmse_median",
                       f"good <= {FIT_OK:.0%}, check <= {FIT_WARN:.0%}")  # fmt: skip
    if "fit.residual_rel" in numbers:
        v = numbers["fit.residual_rel"]
        return Measure("fit residual (relative RMS, noise-weighted)", f"{v:.1%}",
                       grade(v, FIT_OK, FIT_WARN), "fit.residual_rel",
                       f"good <= {FIT_OK:.0%}, check <= {FIT_WARN:.0%}")  # fmt: skip
    return None


def _novel_measure(numbers: dict) -> Measure | None:
    novel = {k.split(".")[1]: v for k, v in numbers.items()
             if k.startswith("novel.") and k.endswith(".rel_rmse_vs_truth")}  # fmt: skip
    rule = f"good <= {NOVEL_OK:.0%}, check <= {NOVEL_WARN:.0%}"
    if novel:
        env = max(novel, key=novel.get)
        others = ", ".join(f"'{k}' {v:.1%}" for k, v in novel.items())
        return Measure(f"novel lighting: the fit vs the true material, unscaled, worst of "
                       f"{len(novel)} maps ({others})", f"{novel[env]:.1%}",
                       grade(novel[env], NOVEL_OK, NOVEL_WARN),
                       f"novel.{env}.rel_rmse_vs_truth", rule)  # fmt: skip
    if "validate.off.median" in numbers:
        v = numbers["validate.off.median"]
        return Measure("held-out lights (rig validate): relative RMSE of the held-out frames, "
                       "median, unscaled", f"{v:.1%}", grade(v, NOVEL_OK, NOVEL_WARN),
                       "validate.off.median", rule)  # fmt: skip
    predicted = {k: v for k, v in numbers.items() if k.startswith("plan.predicted.")}
    if predicted:
        key = max(predicted, key=predicted.get)
        _, _, what = key.partition("plan.predicted.")
        material, _, env = what.rpartition(".")
        return Measure(f"novel lighting, predicted by the plan check (no ground truth, no "
                       f"held-out lights): worst reference material, {material} under '{env}'",
                       f"{predicted[key]:.1%}", grade(predicted[key], NOVEL_OK, NOVEL_WARN), key,
                       rule + " (a prediction: run `rig validate` to measure)")  # fmt: skip
    return None


def _coverage_measure(numbers: dict) -> Measure | None:
    if "plan.theta_d_max_deg" not in numbers:
        return None
    v, need = numbers["plan.theta_d_max_deg"], numbers.get("plan.theta_d_needed_deg", 60.0)
    return Measure("coverage: largest difference angle θd the capture observes",
                   f"{v:.0f} deg", "ok" if v >= need else "warn", "plan.theta_d_max_deg",
                   f"good >= {need:.0f} deg (the Fresnel rise toward grazing)")  # fmt: skip


def summarize(root: Path, numbers: dict, sections: Sequence[Section], *, hint, figure=None,
              brdf_path: Path | None = None) -> Summary:  # fmt: skip
    """The first screen of the report of the session at ``root``; ``hint(command)`` gives the
    command line of a rig subcommand for this session. Adds ``verdict.*`` to ``numbers``."""
    measures = [m for m in (_fit_measure(numbers), _novel_measure(numbers),
                            _coverage_measure(numbers)) if m is not None]  # fmt: skip
    actions: list[str] = []
    statuses = [m.status for m in measures]
    for m in measures:
        numbers[f"verdict.{_category(m)}"] = m.status
    calib = [s for s in sections if s.title.startswith("Calibration:") and s.status != "ok"]
    plausible = numbers.get("verdict.plausibility", "ok")
    if plausible == "bad":
        statuses.append("bad")
        actions.append("The fitted BRDF is not physically plausible (Plausibility section): "
                       "check that the frames are linear radiance and the calibration, then "
                       f"`{hint('reconstruct')}` again.")  # fmt: skip
    short = {_category(m): m for m in measures if m.status != "ok"}
    if "fit" in short:
        actions.append(f"The fit reproduces its own frames only to {short['fit'].text}: check the "
                       "calibration sections (LED directions, probe, normals) and clipped frames, "
                       f"then `{hint('reconstruct')}`.")  # fmt: skip
    if "coverage" in short:
        novel = short.get("novel")
        actions.append((f"Under other lighting the material is {novel.text} off and θd "
                        if novel is not None else "θd ")
                       + f"is observed only up to {short['coverage'].text}: grazing reflection "
                       "(the Fresnel rise) is extrapolated, not measured. Add lights behind the "
                       "object (azimuth > 90 deg from the camera) or turntable angles; `rig plan "
                       "check --plan PLAN --config rig.toml` lists the ones that help most.")  # fmt: skip
    elif "novel" in short:
        actions.append(f"Under other lighting the material is {short['novel'].text} off: capture "
                       "more light directions and turntable angles; `rig plan check --plan PLAN "
                       "--config rig.toml` lists the ones that help most.")  # fmt: skip
    for s in calib:
        step = s.title.split(":", 1)[1].strip()
        if s.status == "missing":
            actions.append(f"Calibrate {step}: `{hint('calibrate ' + step)}`.")
        else:
            actions.append(f"Calibration of {step} rated check: {s.text}.")
            statuses.append("warn")
    if not measures:
        statuses.append("warn")
        actions.append(f"No fitted BRDF to judge: `{hint('reconstruct')}`, then "
                       f"`{hint('report')}`.")  # fmt: skip
    status = worst(statuses)
    numbers["verdict.overall"] = status
    if status == "ok":
        headline = (
            "the material reproduces its frames and other lighting, and the capture "
            "covers the angles that matter."
        )
        export = (
            f"rig brdf export {brdf_path} --format mtlx --out material.mtlx"
            if brdf_path
            else "rig brdf export BRDF.npz --format mtlx --out material.mtlx"
        )
        actions.append(f"Nothing is short. Use the material: `{export}` (or gltf, usd, "
                       "mitsuba, pbrt, merl).")  # fmt: skip
    else:
        good = [_phrase(m) for m in measures if m.status == "ok"]
        short = [_phrase(m) for m in measures if m.status != "ok"]
        if plausible == "bad":
            short.insert(0, "the BRDF is not physically plausible")
        if calib:
            short.append("calibration: " + ", ".join(s.title.split(":", 1)[1].strip()
                                                      for s in calib))  # fmt: skip
        headline = ", ".join(good)
        if short:
            headline += (", but " if good else "") + " and ".join(short)
        headline = (headline or "see the steps below") + "."
    return Summary(status, headline, measures, actions, figure)


def _category(m: Measure) -> str:
    """ "fit", "novel" or "coverage": which of the three numbers ``m`` is."""
    if m.key.startswith("fit."):
        return "fit"
    if m.key == "plan.theta_d_max_deg":
        return "coverage"
    return "novel"


def _phrase(m: Measure) -> str:
    """``m`` in a few words for the headline, good or short."""
    ok = m.status == "ok"
    kind = _category(m)
    if kind == "fit":
        return f"the fit reproduces its frames {'to' if ok else 'only to'} {m.text}"
    if kind == "coverage":
        return f"θd is observed {'up to' if ok else 'only up to'} {m.text}"
    if m.key.startswith("plan.predicted."):
        return f"other lighting is predicted {'within' if ok else 'to be'} {m.text}" + (
            "" if ok else " off"
        )
    return f"under other lighting it is {'within' if ok else ''} {m.text}".replace("  ", " ") + (
        "" if ok else " off"
    )


__all__ = ["summarize", "worst"]
