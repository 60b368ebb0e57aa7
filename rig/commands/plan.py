"""`rig plan check`: will a capture plan determine the material? Predicted before capturing.

From the plan (`capture.plan`), the bench (`rig.config`: LED positions) and the object's expected
normals (a sphere by default, or ``--normals N.exr``), `capture.plancheck` computes the
coverage of (theta_h, theta_d, phi_d), the unobserved / weakly determined basis coefficients,
the predicted novel-lighting error of the reference materials, and greedy suggestions of extra
LED positions (and, for a normal map, turntable angles and environment frames). `rig capture
--dry-run` and `rig doctor` show the short form (`quick_check`, no suggestions).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from rig.errors import ConfigError, InputError

#: the environment of ``environment`` groups: the simulated scene's (sim/defaults/scene.toml)
DEFAULT_ENVIRONMENT = "sunny"
#: environment height (texels) of the planned and the novel lighting
ENV_HEIGHT = 16
#: irradiance of one LED at 1 m in frame units (the simulated scene's [leds] intensity)
LED_IRRADIANCE = 1.0
#: radius (m) of the expected object (the simulated scene's sphere): surface points for LEDs
OBJECT_RADIUS_M = 0.09
DEFAULT_PIXELS = 800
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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="check a capture plan before capturing")
    ps = p.add_subparsers(dest="plan_command", metavar="ACTION", required=True)
    q = ps.add_parser(
        "check",
        help="predict what a plan will determine: coverage, unobserved coefficients, errors",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    q.add_argument("--plan", help="plan TOML (default: the embedded capture/defaults/plan.toml)")
    q.add_argument("--config", help="bench rig.toml (default: the simulated default bench)")
    q.add_argument(
        "--basis",
        default="auto",
        help="fit basis: auto (the multi-frame rule) or a registered name",
    )
    q.add_argument(
        "--normals", help="expected normal map N.exr at turntable angle 0 (default: a sphere)"
    )
    q.add_argument(
        "--environment",
        default=DEFAULT_ENVIRONMENT,
        help=f"environment of 'environment' groups: a preset name or E.exr "
        f"(default {DEFAULT_ENVIRONMENT})",
    )
    q.add_argument(
        "--novel",
        default=None,
        help="comma-separated novel environments (default: studio,overcast)",
    )
    q.add_argument(
        "--pixels",
        type=int,
        default=DEFAULT_PIXELS,
        help=f"sampled object pixels per frame (default {DEFAULT_PIXELS})",
    )
    q.add_argument(
        "--suggestions", type=int, default=3, help="greedy suggestions to make (0: none; default 3)"
    )
    q.add_argument(
        "--solver",
        default="sparsa",
        choices=("sparsa", "frames", "auto", "ridge"),
        help="fit of the prediction: sparsa (the real fit's lasso at a fixed lambda, in Gram "
        "form, solved to a duality gap of 1e-4: default), frames (the same through fit_frames, "
        "capped at 5000 iterations), auto (with its held-out lambda rule: slow), ridge (fast, "
        "rough)",
    )
    q.add_argument(
        "--materials",
        default=None,
        help="comma-separated reference materials (default: all of "
        "capture.plancheck.REFERENCE_MATERIALS)",
    )
    q.add_argument("--json", action="store_true", help="print the check as JSON")
    q.set_defaults(func=cmd_plan_check)


def _environment(spec: str):
    from pathlib import Path

    from reconstruct.envmap import Environment

    if spec.endswith(".exr"):
        from capture.exr import read_exr

        return Environment(read_exr(Path(spec))).downsample(ENV_HEIGHT)
    from sim.environments import make_environment

    return make_environment(spec, ENV_HEIGHT)


def _normals(path: str | None, pixels: int):
    if path is None:
        from capture.plancheck import sphere_pixels

        return None if pixels == DEFAULT_PIXELS else sphere_pixels(pixels=pixels)
    from capture.exr import read_exr
    from capture.plancheck import subsample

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
    environment: str = DEFAULT_ENVIRONMENT,
    novel=None,
    basis: str = "auto",
    pixels: int = DEFAULT_PIXELS,
    suggestions: int = 3,
    solver: str = "sparsa",
    normal_map: bool = False,
    materials=None,
):
    """`capture.plancheck.check_plan_frames` of a plan on a bench (the CLI's defaults)."""
    from capture.plancheck import (
        PREDICTION_ENVIRONMENTS,
        Evaluator,
        arc_candidate,
        check_plan_frames,
        dome_candidates,
        led_candidate,
        plan_frames,
        sphere_pixels,
    )
    from reconstruct.bases import make_basis

    if pixels < 10:
        raise ConfigError(f"plan check: --pixels {pixels} is too few; use >= 10 per frame")
    names = tuple(novel or PREDICTION_ENVIRONMENTS)
    env = (
        _environment(environment)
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
        {k: _environment(k) for k in names},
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
    from capture.plan import parse_plan
    from capture.plancheck import Candidate, plan_frames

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


def cmd_plan_check(args: argparse.Namespace) -> int:
    from capture.plan import load_plan
    from rig.config import load_config

    config = load_config(args.config)
    plan = load_plan(args.plan)
    if args.suggestions < 0:
        raise ConfigError(f"plan check: --suggestions {args.suggestions} must be >= 0")
    novel = [n.strip() for n in args.novel.split(",") if n.strip()] if args.novel else None
    if args.novel is not None and not novel:
        raise ConfigError(f"plan check: --novel {args.novel!r} names no environment")
    check = run_check(
        plan,
        config,
        normals=_normals(args.normals, args.pixels),
        environment=args.environment,
        novel=novel,
        basis=args.basis,
        pixels=args.pixels,
        suggestions=args.suggestions,
        solver=args.solver,
        normal_map=args.normals is not None,
        materials=[m.strip() for m in args.materials.split(",") if m.strip()]
        if args.materials
        else None,
    )
    if args.json:
        print(json.dumps(check.to_dict(), indent=1))
    else:
        print(check.summary())
    return 0
