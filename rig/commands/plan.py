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

from rig.errors import ConfigError
from rig.pipeline.defaults import PLAN_ENVIRONMENT, PLAN_PIXELS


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
        default=PLAN_ENVIRONMENT,
        help=f"environment of 'environment' groups: a preset name or E.exr "
        f"(default {PLAN_ENVIRONMENT})",
    )
    q.add_argument(
        "--novel",
        default=None,
        help="comma-separated novel environments (default: studio,overcast)",
    )
    q.add_argument(
        "--pixels",
        type=int,
        default=PLAN_PIXELS,
        help=f"sampled object pixels per frame (default {PLAN_PIXELS})",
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


def cmd_plan_check(args: argparse.Namespace) -> int:
    from capture.plan import load_plan
    from rig.config import load_config
    from rig.pipeline.plancheck import expected_normals, run_check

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
        normals=expected_normals(args.normals, args.pixels),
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


__all__ = ["register"]
