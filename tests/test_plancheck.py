"""`rig plan check` (issue 13): coverage against hand-computed half/difference angles, unobserved
coefficients flagged only where a plan cannot see them, the prediction on a well-covered and a
badly covered plan, the greedy design step, and the CLI (text, --json, dry-run, doctor)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from capture.plan import load_plan, parse_plan
from capture.plancheck import (
    PREDICTION_TOL,
    Evaluator,
    RowCache,
    Sensor,
    arc_candidate,
    check_plan_frames,
    coefficient_variance,
    coverage,
    design_basis,
    design_criterion,
    dome_candidates,
    frames_of,
    information,
    led_candidate,
    moment_criterion,
    novel_render_rows,
    pair_angles,
    plan_frames,
    sphere_pixels,
    suggest,
)
from reconstruct.envmap import PointLights
from reconstruct.multiframe import GRAZING_THETA_D_DEG, Frame, frames_basis
from rig.cli import main
from rig.config import load_config, ring_positions
from sim.environments import make_environment

EACH = {"name": "lights", "lights": ["each"], "exposures_s": [0.032, 0.004]}
# a bench and plan with a theta_d gap (main c4552a2's defaults: 24 LEDs on the camera's side)
GAP_BENCH = Path(__file__).resolve().parents[1] / "bench" / "fixtures" / "gap_bench.toml"
GAP_PLAN = GAP_BENCH.with_name("gap_plan.toml")


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def test_pair_angles_of_one_light_and_view_are_the_hand_computed_ones():
    # normal +z; view 20 deg toward +x, light 44 deg toward -x (both in the x-z plane): the
    # half vector is 12 deg toward -x, the light 32 deg from it, phi_d 180 (folded: 0)
    n = np.array([[0.0, 0.0, 1.0]])
    v = np.array([[math.sin(math.radians(20)), 0.0, math.cos(math.radians(20))]])
    light = np.array([[-math.sin(math.radians(44)), 0.0, math.cos(math.radians(44))]])
    th, td, pd, ci = pair_angles(n, v, light)
    assert th[0, 0] == pytest.approx(12.0, abs=1e-9)
    assert td[0, 0] == pytest.approx(32.0, abs=1e-9)
    assert pd[0, 0] == pytest.approx(0.0, abs=1e-9) or pd[0, 0] == pytest.approx(180.0)
    assert ci[0, 0] == pytest.approx(math.cos(math.radians(44)))
    # view and light 60 deg apart, on either side of the normal's x-z and y-z planes: h =
    # (1, 1, 2) / sqrt(6), theta_d = 30 deg, and l - v is normal to the plane of h and n, so
    # phi_d = 90 deg
    v2 = np.array([_unit([1.0, 0.0, 1.0])])
    l2 = np.array([_unit([0.0, 1.0, 1.0])])
    th, td, pd, _ = pair_angles(n, v2, l2)
    assert th[0, 0] == pytest.approx(math.degrees(math.acos(2 / math.sqrt(6))), abs=1e-9)
    assert td[0, 0] == pytest.approx(30.0, abs=1e-9)
    assert pd[0, 0] == pytest.approx(90.0, abs=1e-9)
    # a frame with that one light: all of its light (E cos theta_i) lands in the bin whose
    # theta_h, theta_d start at 10, 30 deg (5 deg bins), phi_d's first
    fr = Frame(np.zeros((1, 3)), n, PointLights(light, np.ones((1, 3))), views=v)
    cov = coverage([fr])
    assert cov.pairs == 1 and cov.theta_d_max_deg == pytest.approx(32.0)
    assert cov.histogram[2, 6, 0] == pytest.approx(math.cos(math.radians(44)))
    assert cov.histogram.sum() == cov.histogram[2, 6, 0]
    assert cov.fraction_above(25.0) == 1.0 and cov.fraction_above(35.0) == 0.0


def _plan_of(positions, pixels=60):
    plan = parse_plan({"block": [EACH]})
    return plan_frames(plan, positions, normals=sphere_pixels(32, pixels))


def test_unobserved_theta_d_is_flagged_only_where_the_plan_cannot_see_it():
    basis = design_basis()  # 8 theta_d hats, 0..90 deg
    retro = _plan_of(np.array([[0.0, 0.0, 1.0]]))  # one LED at the camera: theta_d = 0 only
    dome = _plan_of(np.array(dome_candidates(1.0, np.zeros((0, 3)))))
    cache = Evaluator({}, materials=["lambert"]).cache
    v_retro = coefficient_variance(information(retro, basis, Sensor(), cache))
    v_dome = coefficient_variance(information(dome, basis, Sensor(), cache))
    hats = lambda v: v[1:].reshape(basis.n_theta_h, basis.n_theta_d)  # noqa: E731
    # theta_d = 39 deg (hat 3): every theta_h of it unobserved from the camera's direction...
    assert np.all(hats(v_retro)[:, 3] > 0.99)
    # ... and determined by a dome of 48 LEDs around the object (theta_h hats 2-8, 3-43 deg;
    # hat 0 covers theta_h < 0.8 deg, which 60 pixels rarely hit)
    assert np.all(hats(v_dome)[2:9, 3] < 0.05)
    # theta_d from the camera's LED is only its parallax at 1 m: at most half of asin(0.09 / 1)
    # at the rim of the 0.09 m sphere
    reach = coverage([p.frame for p in retro]).theta_d_max_deg
    assert reach <= 0.5 * math.degrees(math.asin(0.09)) and reach > 2.0
    assert coverage([p.frame for p in dome]).theta_d_max_deg > GRAZING_THETA_D_DEG


@pytest.fixture(scope="module")
def default_check():
    cfg = load_config(GAP_BENCH)
    n = sphere_pixels(32, 300)
    planned = plan_frames(
        load_plan(GAP_PLAN),
        cfg.lightstage.led_positions,
        normals=n,
        environment=make_environment("sunny", 16),
    )
    ev = Evaluator(
        {"overcast": make_environment("overcast", 16)},
        materials=["lambert", "plastic r=0.1"],
        eval_pixels=150,
    )
    return planned, ev


def test_prediction_is_small_for_the_lambertian_and_shows_the_theta_d_gap_for_plastic(
    default_check,
):
    planned, ev = default_check
    check = check_plan_frames(planned, ev, plan_name="default")
    errs = check.prediction.errors
    # the Lambertian is in every basis (function 0) and the plan lights it from 24 directions
    assert errs["lambert"]["overcast"] < 0.005
    # the plastic's Fresnel rise lies beyond the theta_d the 24 frontal LEDs reach
    assert errs["plastic r=0.1"]["overcast"] > 0.05
    assert 45.0 < check.coverage.theta_d_max_deg < 50.0
    assert any(
        w.startswith("theta_d gap: the plan observes theta_d only up to 48 deg")
        for w in check.warnings
    )
    doc = check.to_dict()
    assert json.loads(json.dumps(doc))["predicted_novel_error"] == errs


def test_gram_form_prediction_is_certified_and_uses_the_fit_frames_system(default_check):
    from reconstruct.multiframe import frames_basis, stack_rows
    from reconstruct.multiframe.normal_equations import NormalEquations
    from rig.errors import ConfigError

    planned, ev = default_check
    ev.predict(planned)
    # every channel of every material solved to SpaRSA's gap certificate (not the 5000 cap)
    assert set(ev.gaps) == {"lambert", "plastic r=0.1"}
    assert all(np.all(g <= PREDICTION_TOL) for g in ev.gaps.values())
    # the cached normal equations are those of fit_frames' stacked weighted rows
    m, basis = "plastic r=0.1", frames_basis(frames_of(planned))
    ne = NormalEquations.from_rows(*stack_rows(ev.frames(m, planned), basis, assemble=ev.cache))
    parts = [ev.normal_equations(m, p, basis) for p in planned]
    mean = sum(q[3] for q in parts) / sum(p.frame.n_pixels for p in planned)
    G, g, btb = (sum(q[i] for q in parts) / mean for i in range(3))
    np.testing.assert_allclose(G, ne.ata, rtol=1e-9, atol=1e-12 * np.abs(ne.ata).max())
    np.testing.assert_allclose(g, ne.atb, rtol=1e-9, atol=1e-12 * np.abs(ne.atb).max())
    np.testing.assert_allclose(btb, ne.btb, rtol=1e-9)
    # ... and so are those of the whole plan as one block (the fit's path: frames of the same
    # geometry summed as one, the LED frames' rows stacked and sparse)
    Gb, gb, btbb, wb = ev.block_normal_equations(m, planned, basis)
    np.testing.assert_allclose(Gb / mean, ne.ata, rtol=1e-9, atol=1e-12 * np.abs(ne.ata).max())
    np.testing.assert_allclose(gb / mean, ne.atb, rtol=1e-9, atol=1e-12 * np.abs(ne.atb).max())
    np.testing.assert_allclose(btbb / mean, ne.btb, rtol=1e-9)
    assert wb == pytest.approx(sum(q[3] for q in parts), rel=1e-12)
    with pytest.raises(ConfigError, match="draws=0 must be >= 1"):
        ev.predict(planned, draws=0)


def test_greedy_first_pick_lowers_the_design_criterion_and_the_predicted_error(default_check):
    _, ev = default_check
    # the default bench's 24 LEDs alone (no environment frames: cheaper rows for the fine basis)
    planned = _plan_of(load_config(GAP_BENCH).lightstage.led_positions, pixels=200)
    normals, bracket = planned[0].frame.normals, planned[0].exposures_s
    cands = [
        arc_candidate(el, (120.0, 150.0, 180.0, 210.0, 240.0), 1.0, bracket, normals, 1.0, 0.09)
        for el in (0.0, 60.0)
    ]
    cands.append(led_candidate(np.array([0.0, 0.0, 1.0]), bracket, normals, 1.0, 0.09))
    basis = design_basis()
    R = novel_render_rows(ev, basis)
    R = R / np.sqrt(np.mean(R**2))
    G = information(planned, basis, ev.sensor, ev.cache)
    scores = [
        design_criterion(G + information(c.frames, basis, ev.sensor, ev.cache), R) for c in cands
    ]
    # the LED at the camera adds no new theta_d: it is the worst by the criterion, not screened
    assert int(np.argmax(scores)) == 2
    picks = suggest(planned, cands, ev, top=2, screen=2, materials=["plastic r=0.1"])
    assert {id(p.candidate) for p in picks} == {id(cands[0]), id(cands[1])}
    assert all(p.criterion_ratio < 1 for p in picks)
    assert picks[0].prediction.mean() <= picks[1].prediction.mean()  # best predicted first
    before = ev.predict(planned, materials=["plastic r=0.1"]).errors["plastic r=0.1"]["overcast"]
    assert picks[0].prediction.errors["plastic r=0.1"]["overcast"] < before


def test_plan_check_cli_text_and_json(tmp_path, capsys):
    plan = tmp_path / "p.toml"
    rings = ", ".join(f'"led:{k}"' for k in range(24))  # the rings: LEDs in front only
    plan.write_text(f'[[block]]\nname = "lights"\nlights = [{rings}]\nexposures_s = [0.032]\n')
    args = [
        "plan",
        "check",
        "--config",
        str(GAP_BENCH),
        "--plan",
        str(plan),
        "--pixels",
        "40",
        "--suggestions",
        "0",
        "--novel",
        "overcast",
        "--materials",
        "lambert,plastic r=0.1",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("plan 'plan': 24 frames a fit uses (40 sampled pixels each)")
    assert "WARNING: theta_d gap" in out and "plastic r=0.1" in out and "metal" not in out
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 24 and doc["pixels_per_frame"] == 40
    assert set(doc["predicted_novel_error"]) == {"lambert", "plastic r=0.1"}
    assert set(doc["predicted_novel_error"]["plastic r=0.1"]) == {"overcast"}
    assert doc["coverage"]["theta_d_max_deg"] < 60 and doc["suggestions"] == []
    # an expected normal map instead of the sphere, turned with the turntable: at 90 deg only
    # the part of it still facing the camera is seen
    from capture.exr import write_exr
    from reconstruct.render import render_sphere_normals

    write_exr(tmp_path / "n.exr", render_sphere_normals(16).astype(np.float32))
    plan.write_text('[[block]]\nname = "l"\nlights = ["led:3"]\nangles_deg = [0, 90]\n')
    assert main([*args, "--normals", str(tmp_path / "n.exr"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 2 and doc["pixels_per_frame"] == 40
    # bad input: one clear line naming what is wrong
    plan.write_text('[[block]]\nname = "dark"\nlights = ["off"]\n')
    assert main(["plan", "check", "--plan", str(plan)]) == 1
    err = capsys.readouterr().err
    assert "has no frame a fit can use" in err and "Traceback" not in err


def test_dry_run_prints_the_prediction(tmp_path, capsys):
    args = ["capture", "--session", "d", "--dry-run", "--sessions-dir", str(tmp_path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "all limits checked: ok" in out
    assert "predicted novel-lighting error (relative RMSE, unscaled)" in out
    # the default plan's LEDs behind the object reach theta_d 80 deg (issue 22): no gap, and
    # the fit's rule takes the theta_d hats
    assert "coverage: theta_d observed up to 80 deg" in out and "WARNING" not in out
    # "functions per colour channel", the fit's and the report's word for the basis size
    assert re.search(
        r"fit basis: halfdiff_td \(\d+ functions per colour channel, \d+ theta_h x", out
    )
    # the bench and plan before issue 22 (every LED on the camera's side): the gap is named
    gap = ["--config", str(GAP_BENCH), "--plan", str(GAP_PLAN)]
    assert main([*args, *gap]) == 0
    out = capsys.readouterr().out
    assert "WARNING: theta_d gap" in out
    assert re.search(r"fit basis: halfdiff \(\d+ functions per colour channel, \d+ theta_h x", out)


def test_report_section_shows_the_plan_coverage_beside_the_measured_errors(tmp_path):
    from rig.report.plan_section import plan_section

    numbers = {"novel.sunset.rel_rmse_vs_truth": 0.0123}
    measured = "measured: this fit under 'sunset' (vs the true material, unscaled)"
    predicted = "predicted: plastic r=0.1 under 'overcast' (relative RMSE, unscaled)"
    # the default plan reaches theta_d 80 deg (issue 22): no gap, no predicted miss
    doc = {"plan_toml": load_plan(None).source, "config_toml": ""}
    (tmp_path / "session.json").write_text(json.dumps(doc))
    sec = plan_section(tmp_path, numbers)  # shares dry-run's cached check
    table = dict(sec.table)
    assert sec.status == "ok" and "theta_d gap" not in sec.text
    assert table[measured] == "1.2%"
    assert f"{numbers['plan.predicted.plastic r=0.1.overcast']:.1%}" == table[predicted]
    assert numbers["verdict.coverage"] == "ok" and numbers["plan.theta_d_needed_deg"] == 60
    assert 80 <= numbers["plan.theta_d_max_deg"] < 85
    assert sec.figures[0].png.startswith(b"\x89PNG")
    # the plan before issue 22: the gap, in the section and in the coverage verdict
    numbers = {"novel.sunset.rel_rmse_vs_truth": 0.0123}
    doc = {"plan_toml": GAP_PLAN.read_text(), "config_toml": GAP_BENCH.read_text()}
    (tmp_path / "session.json").write_text(json.dumps(doc))
    sec = plan_section(tmp_path, numbers)
    table = dict(sec.table)
    assert sec.status == "warn" and "theta_d gap" in sec.text
    assert f"{numbers['plan.predicted.plastic r=0.1.overcast']:.1%}" == table[predicted]
    assert numbers["verdict.coverage"] == "warn" and 45 < numbers["plan.theta_d_max_deg"] < 50
    (tmp_path / "session.json").write_text("{}")
    assert plan_section(tmp_path, {}).status == "missing"


# -- issue 22: the fast paths give the same numbers -------------------------------------------


def _grazing_leds():
    """8 LEDs of the gap bench's 40 deg ring and 3 behind the object (theta_d past 60 deg)."""
    return np.concatenate(
        [
            load_config(GAP_BENCH).lightstage.led_positions[8:16],
            ring_positions(0.0, 3, 150, 210, 1.0),
        ]
    )


def _grazing_plan(pixels=60):
    """Each of `_grazing_leds` alone, on ``pixels`` of a sphere."""
    return plan_frames(
        parse_plan({"block": [EACH]}), _grazing_leds(), normals=sphere_pixels(32, pixels)
    )


def _turned_pair():
    """One LED behind the object at turntable angles 0 and 90 deg on the default sphere (whose
    image does not turn): two frames of the same geometry."""
    block = {"name": "l", "lights": ["led:9"], "angles_deg": [0.0, 90.0], "exposures_s": [0.032]}
    return plan_frames(parse_plan({"block": [block]}), _grazing_leds())


def test_prefetched_rows_are_those_of_one_assembly_per_frame():
    from reconstruct.bases import make_basis
    from reconstruct.multiframe import NARROW_THETA_D_BASIS, WIDE_THETA_D_BASIS, assemble_rows

    planned = _grazing_plan(40)
    frames = [p.frame for p in planned]
    for name, params in (NARROW_THETA_D_BASIS, WIDE_THETA_D_BASIS):
        basis = make_basis(name, **params)
        cache = RowCache()
        cache.prefetch(basis, frames)
        for fr in frames:
            A = cache(basis, fr.normals, fr.views, fr.lighting, dtype=np.float64, points=fr.points)
            ref = assemble_rows(basis, fr.normals, fr.views, fr.lighting, points=fr.points)
            assert A.shape == ref.shape and np.array_equal(A, ref), (name, fr.name)
    # the turned sphere's frame (same LED, same image) shares the rows of the one at angle 0
    f0, f90 = (p.frame for p in _turned_pair())
    cache.prefetch(basis, [f0, f90])
    a0 = cache(basis, f0.normals, None, f0.lighting, dtype=np.float64, points=f0.points)
    a90 = cache(basis, f90.normals, None, f90.lighting, dtype=np.float64, points=f90.points)
    assert f90.name.startswith("l-a90") and a0 is a90
    ref = assemble_rows(basis, f90.normals, None, f90.lighting, points=f90.points)
    assert np.array_equal(a90, ref)


def test_coverage_counts_frames_of_the_same_geometry_alike():
    f0, f90 = (p.frame for p in _turned_pair())
    once, twice = coverage([f0]), coverage([f0, f90])
    np.testing.assert_allclose(twice.histogram, 2 * once.histogram, rtol=1e-12)
    assert twice.pairs == 2 * once.pairs and twice.theta_d_max_deg == once.theta_d_max_deg


def test_non_negative_basis_is_fitted_with_x_at_least_0_as_fit_frames_does():
    planned = _grazing_plan(80)
    env = {"overcast": make_environment("overcast", 16)}
    gram = Evaluator(env, materials=["plastic r=0.1"], eval_pixels=150)
    frames = Evaluator(env, materials=["plastic r=0.1"], eval_pixels=150, solver="frames")
    p_gram, p_frames = gram.predict(planned), frames.predict(planned)
    assert p_gram.basis["name"] == "halfdiff_td" and p_gram.basis["phi_d"] == "hat"
    X = gram.fit("plastic r=0.1", planned, frames_basis(frames_of(planned)))
    assert X.min() >= 0.0 and np.all(gram.gaps["plastic r=0.1"] <= PREDICTION_TOL)
    # the same optimum as fit_frames' x >= 0 lasso on the stacked rows
    e_gram = p_gram.errors["plastic r=0.1"]["overcast"]
    assert e_gram == pytest.approx(p_frames.errors["plastic r=0.1"]["overcast"], rel=1e-3)


def test_design_criterion_is_the_trace_of_the_posterior_render_variance():
    rng = np.random.default_rng(3)
    A, R = rng.normal(size=(40, 6)), rng.normal(size=(25, 6))
    G = A.T @ A
    direct = np.trace(R @ np.linalg.inv(G + np.eye(6)) @ R.T) / 25
    assert design_criterion(G, R) == pytest.approx(direct, rel=1e-12)
    assert moment_criterion(G, R.T @ R, 25) == pytest.approx(direct, rel=1e-12)
