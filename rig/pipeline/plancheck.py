"""Will a capture plan determine the material? The plan check on a bench (``rig plan check``, the
short form of ``rig capture --dry-run`` and ``rig doctor``), before capturing.

From the plan (`capture.plan`), the bench (`rig.config`: LED positions) and the object's expected
normals (a sphere by default, or a normal map), `capture.plancheck` computes the coverage of
(theta_h, theta_d, phi_d), the unobserved / weakly determined basis coefficients, the predicted
novel-lighting error of the reference materials, and greedy suggestions of extra LED positions
(and, for a normal map, turntable angles and environment frames). `quick_check` is the short
form (no suggestions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.exr import read_exr
from capture.plan import parse_plan
from capture.plancheck import (
    PREDICTION_ENVIRONMENTS,
    Candidate,
    Evaluator,
    arc_candidate,
    check_plan_frames,
    dome_candidates,
    led_candidate,
    plan_frames,
    sphere_pixels,
    subsample,
)
from reconstruct.bases import make_basis
from reconstruct.envmap import Environment
from rig.errors import ConfigError, InputError
from rig.pipeline.defaults import PLAN_ENVIRONMENT, PLAN_PIXELS
from sim.environments import make_environment

#: environment height (texels) of the planned and the novel lighting
ENV_HEIGHT = 16
#: irradiance of one LED at 1 m in frame units (the simulated scene's [leds] intensity)
LED_IRRADIANCE = 1.0
#: radius (m) of the expected object (the simulated scene's sphere): surface points for LEDs
OBJECT_RADIUS_M = 0.09
#: pixels a frame `rig reconstruct --session` fits (its --pixels default): the noise level
FITTED_PIXELS = 2000
#: pixels per frame of the quick check of `rig capture --dry-run` and `rig doctor`
QUICK_PIXELS = 300
#: candidate arcs of extra LEDs behind the object (one frame each): elevations x azimuths (deg)
ARC_ELEVATIONS_DEG = (-30.0, 0.0, 30.0, 60.0)  # (single LEDs on the dome are candidates too)
ARC_AZIMUTHS_DEG = (120.0, 150.0, 180.0, 210.0, 240.0)
#: candidate full rings of 12 LEDs (every 30 deg of azimuth) at these elevations (deg)
RING_ELEVATIONS_DEG = (0.0, -30.0)
RING_AZIMUTHS_DEG = tuple(float(a) for a in range(0, 360, 30))


def planned_environment(spec: str):
    if spec.endswith(".exr"):
        return Environment(read_exr(Path(spec))).downsample(ENV_HEIGHT)

    return make_environment(spec, ENV_HEIGHT)


def expected_normals(path: str | None, pixels: int):
    if path is None:
        return None if pixels == PLAN_PIXELS else sphere_pixels(pixels=pixels)

    nm = np.asarray(read_exr(path), dtype=float)
    if nm.ndim != 3 or nm.shape[2] != 3:
        raise ConfigError(f"plan check: {path} is not a normal map (H, W, 3); got {nm.shape}")
    length = np.linalg.norm(nm, axis=2)
    n = nm[length >= 0.5] / length[length >= 0.5][:, None]
    if len(n) == 0:
        raise ConfigError(f"plan check: {path} has no object pixel (every normal shorter than 0.5)")
    return subsample(n, pixels)


def run_check(
    plan,
    config,
    *,
    normals=None,
    environment: str = PLAN_ENVIRONMENT,
    novel=None,
    basis: str = "auto",
    pixels: int = PLAN_PIXELS,
    suggestions: int = 3,
    solver: str = "sparsa",
    normal_map: bool = False,
    materials=None,
):
    """`capture.plancheck.check_plan_frames` of a plan on a bench (the CLI's defaults)."""
    if pixels < 10:
        raise ConfigError(f"plan check: --pixels {pixels} is too few; use >= 10 per frame")
    names = tuple(novel or PREDICTION_ENVIRONMENTS)
    env = (
        planned_environment(environment)
        if any(e.lights == "environment" for e in plan.exposures(config.lightstage.channels))
        else None
    )
    n = sphere_pixels(pixels=pixels) if normals is None else normals
    planned = plan_frames(
        plan,
        config.lightstage.led_positions,
        normals=normals,
        environment=env,
        led_irradiance=LED_IRRADIANCE,
        object_radius_m=OBJECT_RADIUS_M,
    )
    chosen_materials = {"materials": materials} if materials else {}
    ev = Evaluator(
        {k: planned_environment(k) for k in names},
        solver=solver,
        pixels_fitted=FITTED_PIXELS,
        **chosen_materials,
    )
    leds = [p for p in planned if p.frame.kind == "leds"]
    bracket = leds[0].exposures_s if leds else planned[0].exposures_s
    pos = config.lightstage.led_positions
    radius = float(np.mean(np.linalg.norm(pos, axis=1)))
    cands = []
    if suggestions > 0:
        cands = [
            led_candidate(p, bracket, n, LED_IRRADIANCE, OBJECT_RADIUS_M)
            for p in dome_candidates(radius, pos)
        ]
        cands += [
            arc_candidate(el, ARC_AZIMUTHS_DEG, radius, bracket, n, LED_IRRADIANCE, OBJECT_RADIUS_M)
            for el in ARC_ELEVATIONS_DEG
        ]
        cands += [
            arc_candidate(
                el, RING_AZIMUTHS_DEG, radius, bracket, n, LED_IRRADIANCE, OBJECT_RADIUS_M
            )
            for el in RING_ELEVATIONS_DEG
        ]
    if normal_map and suggestions > 0:
        cands += _angle_candidates(plan, config, normals, env)
    chosen = basis if basis == "auto" else make_basis(basis)
    return check_plan_frames(
        planned, ev, cands, plan_name=plan.name, basis=chosen, suggestions=suggestions
    )


def _angle_candidates(plan, config, normals, env):
    """Extra turntable angles for the plan's LED groups and its environment groups."""

    used = {e.angle_deg for e in plan.exposures(config.lightstage.channels)}
    out = []
    for angle in (45.0, 135.0, 180.0, -45.0, -135.0, -90.0, 90.0):
        if angle in used:
            continue
        for lights, kind in ((["each"], "angle"), (["environment"], "environment")):
            if kind == "environment" and env is None:
                continue
            extra = parse_plan(
                {
                    "name": "extra",
                    "block": [
                        {
                            "name": "extra",
                            "lights": lights,
                            "angles_deg": [angle],
                            "exposures_s": [0.032],
                        }
                    ],
                }
            )
            try:
                frames = plan_frames(
                    extra,
                    config.lightstage.led_positions,
                    normals=normals,
                    environment=env,
                    led_irradiance=LED_IRRADIANCE,
                    object_radius_m=OBJECT_RADIUS_M,
                )
            except InputError:  # the normal map's pixels all face away at this angle
                continue
            what = "every LED" if kind == "angle" else "the environment"
            out.append(
                Candidate(
                    kind,
                    f"add turntable angle {angle:g} deg under {what}",
                    tuple(frames),
                    angle_deg=angle,
                )
            )
    return out


_QUICK: dict[tuple, object] = {}


def quick_check(plan, config):
    """The check without suggestions at `QUICK_PIXELS` pixels a frame (`rig capture --dry-run`,
    `rig doctor`), cached in the process per plan (its blocks) and LED positions."""
    key = (plan.blocks, tuple(map(tuple, config.lightstage.led_positions)))
    if key not in _QUICK:
        if len(_QUICK) >= 8:
            _QUICK.pop(next(iter(_QUICK)))
        _QUICK[key] = run_check(plan, config, pixels=QUICK_PIXELS, suggestions=0)
    return _QUICK[key]


__all__ = ["expected_normals", "quick_check", "run_check"]
