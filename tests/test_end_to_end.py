"""The README's main command, run as a user would in a fresh folder: it must leave a session, its
calibration, a BRDF and a report whose figures are within what docs/benchmarks.md claims, and
the report must open in headless Chromium with every embedded image decoded.

The README command is `<install> && .venv/bin/rig run ...`; the install part is what `.ci/run`
itself does (the suite runs inside that environment), so the test runs the `rig` part with this
environment's interpreter, word for word, in an empty temporary directory.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reconstruct.brdffile import load_brdf
from tests.support.browser import check_page, dump_dom, first_screen, shown_matches

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"

#: what the figures in docs/benchmarks.md support for the default simulated session (issue 11
#: targets; the measured figure of 2026-12-17 in brackets, bench/bench_radiometry.py)
CAMERA_RMS_PX = 0.06  # reprojection RMS (0.043 px measured) + 40%
FRAME_MEDIAN = 0.03  # per-frame fit error, median over the training frames (1.9%)
FIT_POOLED = 0.03  # all frames pooled (1.9%; 4.4% before the probe's compact-source fix)
NOVEL_REL_RMSE = 0.03  # vs the true material, unscaled, in its colour space (1.8% / 1.8%)
CHANNEL_FACTOR = 0.05  # |per-channel least-squares factor - 1| (up to 0.039, sunset blue)
ALBEDO_RATIO = 0.02  # white-furnace albedo at normal incidence vs truth, per channel (<= 0.5%)
NEGATIVE_MERL = 0.005  # negative rho values on the MERL grid (0%)


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text("utf-8")
    return [b.strip() for b in re.findall(r"```sh\n(.*?)```", text, flags=re.S)]


def test_readme_commands_are_what_ci_and_this_test_run():
    main_cmd, test_cmd = readme_commands()[:2]
    assert main_cmd.startswith("python3 -m venv .venv && .venv/bin/pip install -e . && ")
    assert main_cmd.split(" && ")[-1].startswith(".venv/bin/rig run --sim --session s1")
    ci = (ROOT / ".ci" / "run").read_text("utf-8").strip().splitlines()[-1]
    assert ci == test_cmd


@pytest.mark.slow
def test_readme_main_command_end_to_end(tmp_path):
    main_cmd = readme_commands()[0]
    argv = shlex.split(main_cmd.split(" && ")[-1])
    assert argv[0] == ".venv/bin/rig"
    env = {k: v for k, v in os.environ.items() if k != "RIG_SESSIONS_DIR"}
    proc = subprocess.run(
        [sys.executable, "-m", "rig", *argv[1:]],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=3000,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    session = tmp_path / "sessions" / "s1"

    # the session: complete and verified
    verify = subprocess.run(
        [sys.executable, "-m", "rig", "session", "verify", "--session", "s1"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stdout + verify.stderr
    journal = [json.loads(ln) for ln in (session / "journal.jsonl").read_text().splitlines() if ln]
    frames = [r for r in journal if r.get("kind") == "frame"]
    assert len(frames) == len({r["step"] for r in frames}) > 100

    # calibration written by rig calibrate, not copied from the simulator
    calib = session / "calibration"
    for name in ("camera.json", "lights.json", "environment.exr", "normals.exr"):
        assert (calib / name).is_file(), f"calibration/{name} missing"
    camera = json.loads((calib / "camera.json").read_text())
    rms = camera.get("rms_px", camera.get("report", {}).get("rms_px"))
    assert rms is not None and rms <= CAMERA_RMS_PX

    # the BRDF: in the processed frames' space, plausible
    brdf = load_brdf(session / "reconstruct" / "brdf.npz")
    assert np.all(np.isfinite(brdf.coefficients)) and np.count_nonzero(brdf.coefficients) > 0
    assert brdf.colour_space == "ACEScg"
    assert brdf.diagnostics["plausibility"]["plausible"] is True

    # the report and its numbers
    html_path = session / "reconstruct" / "report.html"
    numbers = json.loads((session / "reconstruct" / "report.json").read_text())
    assert numbers["capture.frames"] == len(frames)
    assert numbers["fit.frame_rel_rmse_median"] <= FRAME_MEDIAN
    assert numbers["fit.leds.frame_rel_rmse_median"] <= FRAME_MEDIAN
    assert numbers["fit.pooled_rel_rmse"] <= FIT_POOLED
    for env_name in ("sunny", "sunset"):  # unscaled, one colour space (issue 11)
        assert numbers[f"novel.{env_name}.rel_rmse_vs_truth"] <= NOVEL_REL_RMSE
        factor = np.asarray(numbers[f"novel.{env_name}.channel_factor"])
        assert np.all(np.abs(factor - 1.0) <= CHANNEL_FACTOR), factor
    ratio = np.asarray(numbers["plausibility.albedo_ratio_vs_truth"])
    assert np.all(np.abs(ratio - 1.0) <= ALBEDO_RATIO), ratio
    assert numbers["plausibility.negative_fraction_merl"] <= NEGATIVE_MERL

    ARTIFACTS.mkdir(exist_ok=True)
    attrs = check_page(html_path, ARTIFACTS / "report-s1.png")
    assert attrs.get("ready") == "1" and attrs.get("errors") == "0"
    assert int(attrs["images"]) >= 12 and attrs["images-ok"] == attrs["images"]
    assert (ARTIFACTS / "report-s1.png").stat().st_size > 10_000
    # the first screen: one verdict and the three numbers behind it, each as in report.json
    screen = first_screen(dump_dom(html_path))
    assert screen["verdict"] == numbers["verdict.overall"]
    assert len(screen["rows"]) == 3 and screen["rows"][0][0] == "fit.frame_rel_rmse_median"
    for key, _, text, _, _ in screen["rows"]:
        assert shown_matches(text, numbers[key]), (key, text, numbers[key])
