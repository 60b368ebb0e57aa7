"""The report read at a glance (issue 25): one verdict from three numbers with the next action,
the same verdicts in report.json and on the contact sheet, rows in words with units, the
novel-lighting verdict from the unscaled error alone, one colour space per printed albedo,
plots that read (polar labels apart, turntable residuals in angle order), rerun hints that
keep the sessions folder and quote paths."""

from __future__ import annotations

import json
import shlex

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from reconstruct.bases import make_basis
from reconstruct.brdf import make_brdf
from reconstruct.colourspace import rgb_matrix
from reconstruct.fit import FittedBRDF
from reconstruct.plausibility import plausibility
from rig.report.contact_sheet import STATUS_RGB, contact_sheet
from rig.report.html import STATUS_WORDS, Figure, Page, Section, image_png, render_page
from rig.report.plots import lobes, turntable_axes
from rig.report.session_report import (
    calibration_sections,
    fit_rows,
    novel_lighting_section,
    plausibility_section,
    rerun_hint,
)
from rig.report.summary import summarize
from tests.support.browser import dump_dom, first_screen, shown_matches

#: report.json of `rig run --sim --session s1` (2026-12-22), the numbers the first screen uses
SESSION_NUMBERS = {
    "fit.frame_rel_rmse_median": 0.01891975194092218,
    "fit.residual_rel": 0.032335056620393404,
    "novel.sunny.rel_rmse_vs_truth": 0.017901742988688456,
    "novel.sunset.rel_rmse_vs_truth": 0.01844299678617253,
    "novel.sunset.channel_factor": [0.9974510182875489, 1.0067351275671796, 1.0385876157784306],
    "novel.studio.rel_rmse_vs_truth": 0.0428,
    "plan.theta_d_max_deg": 47.58034749232178,
    "plan.theta_d_needed_deg": 60.0,
    "verdict.plausibility": "ok",
}


def _lambert(albedo, space="linear-sRGB", to_space=None) -> FittedBRDF:
    basis = make_basis("halfdiff", n_theta_h=5, n_theta_d=1, n_phi_d=1)
    coef = np.zeros((3, basis.n_functions))
    a = np.asarray(albedo, float)
    coef[:, 0] = a if to_space is None else rgb_matrix(space, to_space) @ a
    return FittedBRDF(basis, coef, colour_space=to_space or space)


def _truth_session(tmp_path, material: dict, space: str = "linear-sRGB"):
    root = tmp_path / "s"
    (root / "truth").mkdir(parents=True)
    doc = {"object": {"material": material, "colour_space": space}}
    (root / "truth" / "scene.json").write_text(json.dumps(doc))
    return root


def _hint(command: str) -> str:
    return f"rig {command} --session s1"


def test_verdict_is_the_worst_number_and_says_what_to_do():
    numbers = dict(SESSION_NUMBERS)
    s = summarize(None, numbers, [], hint=_hint)
    assert s.status == "warn" and numbers["verdict.overall"] == "warn"
    assert [m.key for m in s.measures] == ["fit.frame_rel_rmse_median",
                                           "novel.studio.rel_rmse_vs_truth",
                                           "plan.theta_d_max_deg"]  # fmt: skip
    assert [m.text for m in s.measures] == ["1.9%", "4.3%", "48 deg"]
    assert (numbers["verdict.fit"], numbers["verdict.novel"], numbers["verdict.coverage"]) == (
        "ok", "warn", "warn")  # fmt: skip
    assert any("rig plan check" in a and "behind the object" in a for a in s.actions)
    # everything in reach: good, and the next action is to use the material
    good = {**SESSION_NUMBERS, "novel.studio.rel_rmse_vs_truth": 0.02, "plan.theta_d_max_deg": 70}
    s = summarize(None, good, [], hint=_hint, brdf_path="s/reconstruct/brdf.npz")
    assert s.status == "ok" and "rig brdf export s/reconstruct/brdf.npz" in s.actions[-1]
    # an implausible BRDF is poor whatever its numbers; a missing calibration step is named
    bad = {**good, "verdict.plausibility": "bad"}
    missing = Section("Calibration: lights", "not calibrated", status="missing")
    s = summarize(None, bad, [missing], hint=_hint)
    assert s.status == "bad" and "not physically plausible" in s.headline
    assert "`rig calibrate lights --session s1`" in " ".join(s.actions)
    # no ground truth: the plan check's prediction, said as such
    real = {"fit.frame_rel_rmse_median": 0.02, "plan.theta_d_max_deg": 70.0,
            "plan.predicted.plastic r=0.1.overcast": 0.127, "plan.predicted.lambert.studio": 0.0}  # fmt: skip
    s = summarize(None, real, [], hint=_hint)
    assert "predicted by the plan check" in s.measures[1].label and s.measures[1].text == "12.7%"
    assert s.status == "bad"


def test_novel_verdict_comes_from_the_unscaled_error_not_the_channel_factor(tmp_path):
    """A fit 4% high in blue only (the sunset factor of the default session reads 1.039) is
    1% off unscaled: good, with the factor printed as a diagnostic."""
    truth = np.array([0.45, 0.20, 0.08])
    root = _truth_session(tmp_path, {"model": "lambert", "albedo": truth.tolist()})
    numbers: dict = {}
    sec = novel_lighting_section(root, _lambert(truth / np.array([1, 1, 1.04])), numbers, size=24)
    factor = numbers["novel.sunset.channel_factor"]
    assert abs(factor[2] - 1.04) < 2e-3  # the diagnostic sees the blue channel
    assert (
        max(numbers[f"novel.{e}.rel_rmse_vs_truth"] for e in ("sunny", "sunset", "studio")) < 0.03
    )
    assert sec.status == "ok" and numbers["verdict.novel"] == "ok"
    assert "diagnostic" in sec.text and "not part of the verdict" in sec.text


def _first_screen_page(tmp_path):
    numbers = dict(SESSION_NUMBERS)
    fig = Figure("the material", image_png(np.full((30, 90, 3), 0.4), exposure=1.0), "spheres")
    calib = Section(
        "Calibration: camera", "quality: good", (), (("reprojection error, RMS", "0.043 px"),)
    )
    summary = summarize(tmp_path, numbers, [calib], hint=_hint, figure=fig)
    page = Page("rig report: session s1", str(tmp_path), (calib,), summary)
    html_path = tmp_path / "report.html"
    html_path.write_text(render_page(page), "utf-8")
    (tmp_path / "report.json").write_text(json.dumps(numbers))
    return page, html_path


def test_first_screen_in_chromium_shows_the_verdict_and_the_numbers_of_report_json(tmp_path):
    _, html_path = _first_screen_page(tmp_path)
    numbers = json.loads((tmp_path / "report.json").read_text())
    screen = first_screen(dump_dom(html_path))
    assert screen["verdict"] == numbers["verdict.overall"] == "warn"
    assert screen["word"] == STATUS_WORDS["warn"] == "check"
    assert len(screen["rows"]) == 3
    categories = {"fit": "verdict.fit", "novel": "verdict.novel", "plan": "verdict.coverage"}
    for key, label, text, status, word in screen["rows"]:
        assert shown_matches(text, numbers[key]), (key, text, numbers[key])
        assert status == numbers[categories[key.split(".")[0]]] and word == STATUS_WORDS[status]
        assert label and "_" not in label
    # a wrong number would be caught: the check is not vacuous
    assert not shown_matches("1.8%", numbers["fit.frame_rel_rmse_median"])


def test_contact_sheet_starts_with_the_verdict_and_captions_every_figure(tmp_path):
    page, _ = _first_screen_page(tmp_path)
    tile = image_png(np.full((40, 60, 3), (0.02, 0.02, 0.8)), exposure=1.0)
    sec = Section("Capture", "", (Figure("blue", tile, "a blue tile", (("value", "0.8"),)),))
    page = Page(page.title, page.subtitle, (sec,), page.summary)
    sheet = contact_sheet(page, width=600)
    warn = np.all(np.abs(sheet.astype(int) - STATUS_RGB["warn"]) < 30, axis=2)
    blue = (sheet[..., 2] > 150) & (sheet[..., 0] < 80)
    rows_warn, rows_blue = np.nonzero(warn.any(axis=1))[0], np.nonzero(blue.any(axis=1))[0]
    assert rows_warn.size > 10 and rows_blue.size > 10
    assert rows_warn.min() < rows_blue.min()  # the verdict (in its colour) before the figures
    below = sheet[rows_blue.max() + 2 :, :200]
    assert (below.min(axis=2) < 100).sum() > 50  # text under the tile: its caption and numbers
    bare = contact_sheet(Page("p", "", (sec,)), width=600)
    assert not np.all(np.abs(bare.astype(int) - STATUS_RGB["warn"]) < 30, axis=2).any()


def test_polar_lobe_radial_labels_do_not_overlap():
    brdf = make_brdf("cook_torrance", diffuse=[0.45, 0.2, 0.08], specular=[0.04] * 3,
                     roughness=0.25, fresnel="schlick")  # fmt: skip
    fig = plt.figure(figsize=(4.3, 3.9))
    polar = fig.add_subplot(1, 1, 1, projection="polar")
    lobes(polar, brdf)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in polar.get_yticklabels()
             if t.get_visible() and t.get_text()]  # fmt: skip
    plt.close(fig)
    assert 2 <= len(boxes) <= 4
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)


def test_turntable_residuals_are_joined_in_angle_order():
    commanded, residual = [-15.0, -45.0, 15.0, 45.0], [0.0, 0.0125, 0.0079, 0.0023]
    fig, ax = plt.subplots()
    turntable_axes(ax, commanded, residual, 1.00033, 0.018)
    x, y = ax.lines[0].get_xdata(), ax.lines[0].get_ydata()
    assert list(x) == [-45.0, -15.0, 15.0, 45.0] and list(y) == [0.0125, 0.0, 0.0079, 0.0023]
    assert "scale 1.0003" in ax.get_title()
    plt.close(fig)


TURNTABLE_DOC = {
    "advice": [], "axis_camera": [-0.00022, -0.99999997, -0.00011],
    "commanded_deg": [-15.0, -45.0, 15.0, 45.0], "format": "rig-turntable/1",
    "measured_deg": [0.0, -29.99736, 30.01783, 60.02208], "offset_deg": 0.01794,
    "point_camera_m": [0.00019, -0.00011, 0.99963], "residual_deg": [0.0, 0.01253, 0.00794, 0.0023],
    "residual_deg_max": 0.01253, "scale": 1.0003296707720728, "translation_residual_m": 6.995e-05,
}  # fmt: skip


def test_calibration_rows_are_words_with_units(tmp_path):
    root = tmp_path / "s1"
    (root / "calibration").mkdir(parents=True)
    (root / "calibration" / "turntable.json").write_text(json.dumps(TURNTABLE_DOC))
    numbers: dict = {}
    secs = {s.title: s for s in calibration_sections(root, numbers)}
    table = dict(secs["Calibration: turntable"].table)
    assert table["angle scale, measured / commanded"] == "1.0003"  # as in the plot title
    assert table["commanded angles, in capture order"] == "-15, -45, 15, 45 deg"
    assert table["measured rotation from the first view (commanded -15 deg)"] == (
        "0.00, -30.00, 30.02, 60.02 deg")  # fmt: skip
    assert table["commanded rotation from the first view"] == "0.00, -30.00, 30.00, 60.00 deg"
    assert table["board position residual about the axis"] == "0.07 mm"
    for label, value in table.items():
        assert "_" not in label and value.strip(), (label, value)
    assert numbers["calibration.turntable.scale"] == TURNTABLE_DOC["scale"]
    assert numbers["verdict.calibration.turntable"] == "ok"
    # a missing step names the command, with this session's folder, quoted
    assert f"--sessions-dir {shlex.quote(str(tmp_path))}" in secs["Calibration: lights"].text


def test_fit_rows_say_what_the_fit_did_in_words():
    brdf = _lambert([0.4, 0.3, 0.2])
    brdf = FittedBRDF(brdf.basis, brdf.coefficients, colour_space="ACEScg", settings={
        "basis_params": {"n_theta_h": 5, "n_theta_d": 1, "n_phi_d": 1}, "frames": 50,
        "input": {"angles_deg": [0.0, 90.0], "skipped": {"calibration board in view": 16}},
        "pixels": 100000, "pixels_masked": 1465500, "lambda_kind": "fraction", "lambda_value": 1e-6,
    }, diagnostics={
        "auto": {"chosen_fraction": 1e-06}, "residual_rel": 0.0323,
        "multiframe": {"memory_limit": 2147483648, "stacked_bytes": 237600000, "mode": "stacked",
                       "engine": "local", "cv_folds": 4, "cv_by": "frame",
                       "relative_residual": [0.0302, 0.0227, 0.0413]},
    })  # fmt: skip
    rows = dict(fit_rows(brdf))
    assert len(rows) == len(fit_rows(brdf))  # every label once
    assert rows["basis"].startswith(f"halfdiff: {brdf.basis.n_functions} functions per colour")
    assert rows["regularisation λ"] == "1e-06 x λmax, chosen on held-out frames"
    assert rows["solved as"] == (
        "the stacked system in memory (226.6 MiB of a 2.0 GiB limit), on this machine")  # fmt: skip
    assert rows["colour space of the BRDF file"] == "ACEScg"
    assert rows["fit residual, R / G / B (relative RMS, noise-weighted)"] == "3.0 / 2.3 / 4.1 %"
    assert not [k for k in rows if "_" in k or "." in k.split(" ")[0]]


def test_plausibility_is_printed_in_the_brdf_files_space(tmp_path):
    """`rig reconstruct` judges the file's BRDF in its own space; the report shows the same
    number, named, not the one of another space."""
    albedo = np.array([0.45, 0.20, 0.08])
    root = _truth_session(tmp_path, {"model": "lambert", "albedo": albedo.tolist()})
    fit = _lambert(albedo, to_space="ACEScg")  # the Lambertian term is a / pi
    numbers: dict = {}
    sec = plausibility_section(root, fit, numbers)
    own = plausibility(fit).max_albedo
    srgb = plausibility(fit.in_space("linear-sRGB")).max_albedo
    assert abs(own - srgb) > 0.02  # the two spaces really give two numbers
    assert (
        numbers["plausibility.max_albedo"] == own
        and numbers["plausibility.colour_space"] == "ACEScg"
    )
    rows = dict(sec.table)
    key = next(k for k in rows if k.startswith("directional albedo, largest"))
    assert "(ACEScg)" in key and rows[key].startswith(f"{own:.3f}")
    np.testing.assert_allclose(numbers["plausibility.albedo_ratio_vs_truth"], 1.0, atol=5e-3)


def test_reconstruct_and_the_report_print_one_albedo_in_one_space(tmp_path):
    """`rig reconstruct`'s summary and the report's plausibility section: the same number for
    the same BRDF, each naming the space (ACEScg for a session's fit)."""
    from pathlib import Path
    from types import SimpleNamespace

    from rig.pipeline.fit import summary

    base = _lambert([0.45, 0.20, 0.08], to_space="ACEScg")
    fit = FittedBRDF(base.basis, base.coefficients, colour_space="ACEScg",
                     settings={"pixels": 10, "pixels_masked": 20, "lambda_kind": "fraction",
                               "lambda_value": 1e-3},
                     diagnostics={"channels": [{"residual_rel": 0.01}] * 3})  # fmt: skip
    rep = plausibility(fit)
    line = summary(fit, rep, SimpleNamespace(description={"source": "s1"}), Path("m.npz"))
    numbers: dict = {}
    plausibility_section(tmp_path, fit, numbers)
    assert f"directional albedo at most {numbers['plausibility.max_albedo']:.3f} in ACEScg" in line


def test_rerun_hint_keeps_the_sessions_folder_and_quotes_it(tmp_path, monkeypatch):
    monkeypatch.delenv("RIG_SESSIONS_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    assert rerun_hint("reconstruct", tmp_path / "sessions" / "s1") == "rig reconstruct --session s1"
    odd = tmp_path / "my sessions" / "it's"
    hint = rerun_hint("calibrate lights", odd)
    assert shlex.split(hint) == ["rig", "calibrate", "lights", "--session", "it's",
                                 "--sessions-dir", str(tmp_path / "my sessions")]  # fmt: skip


def test_a_fit_without_a_report_gets_the_same_verdict():
    from rig.pipeline.verdict import fit_verdict

    status, line = fit_verdict(0.019)
    assert status == "ok" and line.startswith("Verdict: good: ")
    assert "1.9%, good" in line and "no true material" in line
    status, line = fit_verdict(0.019, {"sunny": 0.018, "sunset": 0.05, "studio": 0.02})
    assert (
        status == "warn" and "worst of the maps 5.0% ('sunny' 1.8%" in line and ", check (" in line
    )
    assert fit_verdict(0.2)[0] == "bad"
