"""Fit and save: the sparse BRDF fit of `Measurements` (one image) or of a `FrameInput` (many
frames), its plausibility check, the summary paragraph and the BRDF file; `reconstruct` picks the
input source the options name (``rig reconstruct``).

The fit itself is `reconstruct.fit.fit_brdf` / `reconstruct.multiframe.fit_frames` (on Dask when
the normal equations are streamed); a spatially varying fit goes to `rig.pipeline.spatial`.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from reconstruct.bases import DEFAULT_BASIS, make_basis
from reconstruct.brdffile import save_brdf
from reconstruct.coverage import frames_coverage
from reconstruct.distributed import dask_client
from reconstruct.envmap import Environment
from reconstruct.fastrender import SAFETY, assemble_by_map
from reconstruct.fit import SINGLE_IMAGE_BASIS, FittedBRDF, fit_brdf
from reconstruct.metrics import frame_errors
from reconstruct.multiframe import (
    GRAZING_THETA_D_DEG,
    choose_mode,
    count_rows,
    fit_frames,
    frames_basis,
    get_frame,
    theta_d_reach,
)
from reconstruct.pixelbudget import fit_pixels
from reconstruct.plausibility import RESIDUAL_LIMIT, plausibility
from reconstruct.quadrature import merged_for_rows
from reconstruct.render import MAP_MIN_PIXELS
from reconstruct.sparsa import parse_lambda
from rig.errors import ConfigError
from rig.pipeline.defaults import DEFAULT_FRAME_PIXELS, DEFAULT_PIXELS, SESSION_BRDF
from rig.pipeline.frames import FRAME_SOURCES, FrameInput, _bar
from rig.pipeline.inputs import SOURCES, Measurements
from rig.pipeline.sessions import sessions_dir
from rig.pipeline.spatial_fit import spatial_fit_and_save
from rig.pipeline.verdict import VERDICT_ENVIRONMENTS, fit_verdict, truth_errors
from rig.progress import progress_bar

#: relative RMSE the merged environment quadrature may add to the fit's system-matrix rows
#: (on the 512 x 512 benchmark sphere under sunny: 710 of 8192 terms, the novel-lighting error
#: no worse than the full quadrature's; docs/benchmarks.md, issue 14)
QUADRATURE_TOLERANCE = 5e-3


# ---------------------------------------------------------------------------------------------
# progress


_STAGES = {"assemble": "system matrix", "lambda": "lambda (held out)", "solve": "SpaRSA"}


class _Bars:
    """tqdm bars (stderr) per stage, fed by the fit's progress(stage, advance, total) hook."""

    def __init__(self, mode: str = "auto"):
        self.bars: dict = {}
        self.mode = mode

    def __call__(self, stage: str, advance: int, total: int) -> None:
        bar = self.bars.get(stage)
        if bar is None:
            unit = "px" if stage == "assemble" else "fit"
            bar = progress_bar(mode=self.mode, total=total, desc=_STAGES.get(stage, stage),
                               unit=unit, leave=False)  # fmt: skip
            self.bars[stage] = bar
        bar.update(advance)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


# ---------------------------------------------------------------------------------------------
# options


def parse_basis_params(items: list[str] | None) -> dict:
    params: dict = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--basis-param {item!r}: expected KEY=VALUE, e.g. n_theta_h=32")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params


def lambda_arg(text: str):
    kind, value = parse_lambda(text)
    return text if kind != "abs" else value


# ---------------------------------------------------------------------------------------------
# one image


def fit_and_save(meas: Measurements, args: argparse.Namespace) -> int:
    """Fit, check plausibility, print the summary paragraph and save the BRDF file."""
    name = SINGLE_IMAGE_BASIS if args.basis in (None, "auto") else args.basis
    basis = make_basis(name, **parse_basis_params(args.basis_param))
    rows, record = _map_rows(meas, basis) if args.pixels is None else (None, {})
    lighting, quadrature = (meas.lighting, None) if rows else fit_lighting(meas, basis)
    pixels = args.pixels
    if pixels is None and rows is None:
        pixels, why = fit_pixels(meas.b.shape[0], basis, _lit_terms(meas.normals, lighting),
                                 int(np.shape(lighting.weighted)[-1]))  # fmt: skip
        if pixels is not None:
            print(f"rig reconstruct: fitting {why}", file=sys.stderr)
    bars = _Bars(getattr(args, "progress", "auto"))
    try:
        fitted = fit_brdf(
            meas.b, meas.normals, lighting, views=meas.views, basis=basis,
            lam=lambda_arg(args.lam), pixels=pixels, rng=args.seed,
            dtype=np.float32 if args.float32 else np.float64, progress=bars,
            assemble_rows=rows,
        )  # fmt: skip
    finally:
        bars.close()
    report = plausibility(fitted)
    settings = dict(fitted.settings, **{"input": meas.description, "seed": args.seed})
    if quadrature is not None:
        settings["quadrature"] = quadrature
    if record:
        settings["quadrature"] = record["report"]
    diagnostics = dict(fitted.diagnostics, plausibility=report.summary())
    fitted = FittedBRDF(fitted.basis, fitted.coefficients, settings, diagnostics,
                        colour_space=meas.colour_space)  # fmt: skip
    out = save_brdf(args.out, fitted)
    print(summary(fitted, report, meas, out))
    return implausible_exit(report, out)


def fit_lighting(meas: Measurements, basis) -> tuple[object, dict | None]:
    """The lighting the fit assembles with: an environment's quadrature with dim texels merged
    while the system-matrix rows stay within `QUADRATURE_TOLERANCE` (measured on sample pixels:
    `reconstruct.quadrature.merged_for_rows`), and the record of that choice; any other
    lighting as it is (None)."""
    if not isinstance(meas.lighting, Environment):
        return meas.lighting, None
    return merged_for_rows(basis, meas.normals, meas.views, meas.lighting, QUADRATURE_TOLERANCE)


def _map_rows(meas: Measurements, basis):
    """(assembly through a reflectance map of rows over normals, a dict its report goes into)
    for an orthographic view under an environment with enough pixels, else (None, {})."""
    if not isinstance(meas.lighting, Environment) or meas.views is not None:
        return None, {}
    if meas.b.shape[0] < MAP_MIN_PIXELS:
        return None, {}
    record: dict = {}

    def rows(basis, normals, views, lighting, *, dtype=np.float64, progress=None):
        unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        A, how = assemble_by_map(basis, unit, None, lighting,
                                 tolerance=SAFETY * QUADRATURE_TOLERANCE)  # fmt: skip
        record["report"] = {k: v for k, v in asdict(how).items() if k != "tried"}
        if progress is not None:
            progress(normals.shape[0])
        return A.astype(dtype, copy=False)

    return rows, record


def _lit_terms(normals: np.ndarray, lighting, sample: int = 2000) -> float:
    """Average number of lit lighting terms above a pixel's horizon (on ~``sample`` pixels)."""
    w = np.asarray(lighting.weighted).reshape(len(lighting.directions), -1)
    d = np.asarray(lighting.directions)[np.any(w != 0, axis=1)]
    n = np.asarray(normals, dtype=float)
    n = n[:: max(1, n.shape[0] // sample)]
    return float(np.mean(np.sum(n @ d.T > 0, axis=1)))


def summary(fitted, report, meas: Measurements, out: Path) -> str:
    d = fitted.diagnostics
    res = ", ".join(f"{100 * c['residual_rel']:.2f}%" for c in d["channels"])
    nnz = "/".join(str(k) for k in fitted.nnz)
    s = fitted.settings
    if "auto" in d:
        lam = f"{d['auto']['chosen_fraction']:g} lambda_max (auto, held-out pixels)"
    elif s["lambda_kind"] == "fraction":
        lam = f"{s['lambda_value']:g} lambda_max"
    else:
        lam = f"{s['lambda_value']:g}"
    src = meas.description.get("image", meas.description.get("source", "the input"))
    return (
        f"Fitted basis {fitted.basis.name!r} ({fitted.basis.n_functions} functions) to "
        f"{s['pixels']} of {s['pixels_masked']} object pixels of {src}; fit residual (relative "
        f"RMS, R/G/B) {res}; non-zero coefficients {nnz} of {fitted.basis.n_functions}; "
        f"lambda {lam}. Plausibility: {100 * report.negative_fraction:.2f}% negative values, "
        f"reciprocity error {report.reciprocity_error:.2g}, directional albedo at most "
        f"{report.max_albedo:.3f} in {fitted.colour_space} "
        f"({'energy conserving' if report.energy_conserving else 'gains energy'}); "
        f"{'plausible' if report.plausible else 'NOT PLAUSIBLE'}. Wrote {out}."
    )


def implausible_exit(report, out: Path, hint: str = "") -> int:
    """0 when the fit is plausible; else one clear message on stderr and 1 (the file is kept
    for inspection: nothing is lost). ``hint``: a further sentence for this input."""
    if report.plausible:
        return 0
    print(
        f"rig reconstruct: the fitted BRDF is not physically plausible: {report.problems()}. "
        f"It was written to {out} for inspection; check that the input is linear radiance in "
        "the lighting's units, the normals and the lighting, or capture more views or lights"
        + (f"; {hint}" if hint else ""),
        file=sys.stderr,
    )
    return 1


def spatial_hint(report, args: argparse.Namespace) -> str:
    """The spatially varying fit, named when one material leaves too large a residual of a
    session (a textured object: one BRDF cannot explain pixels of different albedo)."""
    session = getattr(args, "session", None)
    if not session or report.residual_rel is None or report.residual_rel <= RESIDUAL_LIMIT:
        return ""
    return (f"if the object is textured, fit a spatially varying material: rig reconstruct "
            f"--session {session} --spatial albedo (or --spatial materials:2)")  # fmt: skip


# ---------------------------------------------------------------------------------------------
# many frames


def fit_frames_and_save(inp: FrameInput, args: argparse.Namespace) -> int:
    """Fit every frame, check plausibility, print the summary and save the BRDF file."""
    frames = inp.frames
    if args.basis is None and not args.basis_param and not getattr(args, "video", None):
        args.basis = session_basis(frames)  # a video keeps DEFAULT_BASIS (see session_basis)
    args.basis = args.basis or DEFAULT_BASIS
    if args.basis == "auto":
        if args.basis_param:
            raise ConfigError("--basis-param: not allowed with --basis auto (the rule sets them)")
        basis = frames_basis(frames)
    else:
        basis = make_basis(args.basis, **parse_basis_params(args.basis_param))
    if getattr(args, "spatial", "off") != "off":
        code = spatial_fit_and_save(inp, args, basis)
        if code is not None:
            return code
    n = len(frames)
    C = get_frame(frames, 0).n_channels
    kw = {
        "lam": lambda_arg(args.lam),
        "mode": args.mode,
        "memory_limit": None if args.memory_limit is None else int(args.memory_limit * 2**20),
        "dtype": np.float32 if args.float32 else np.float64,
        "batch_size": args.batch_frames,
    }
    planned = choose_mode(count_rows(frames), basis.n_functions, C, dtype=kw["dtype"],
                          mode=args.mode, memory_limit=kw["memory_limit"], n_frames=n)  # fmt: skip
    use_dask = args.scheduler is not None or (planned.mode == "streamed" and not args.no_dask)
    bar = _bar("frames", "frame", n, args)
    last = [0]

    def progress(done: int, total: int) -> None:
        bar.update(done - last[0])
        last[0] = done

    try:
        if use_dask:
            with dask_client(
                args.scheduler, n_workers=args.workers, dashboard=args.dashboard
            ) as client:
                result = fit_frames(frames, basis, client=client, progress=progress, **kw)
        else:
            result = fit_frames(frames, basis, progress=progress, **kw)
    finally:
        bar.close()
    fitted = result.brdf
    relative = inp.description.get("radiometry") == "relative"
    report = plausibility(fitted, relative=relative)
    settings = dict(fitted.settings, pixels_masked=inp.masked_pixels * n,
                    input=inp.description, seed=args.seed,
                    radiometry="relative" if relative else "absolute")  # fmt: skip
    # where the frames observed the BRDF (the rest is extrapolated): `rig brdf export` projects
    # onto the principled model over it, the report shades the rest (docs/formats.md)
    settings["coverage"] = frames_coverage(get_frame(frames, i) for i in range(n))
    diagnostics = dict(fitted.diagnostics, plausibility=report.summary())
    fitted = FittedBRDF(fitted.basis, fitted.coefficients, settings, diagnostics,
                        colour_space=inp.colour_space)  # fmt: skip
    out = save_brdf(args.out, fitted)
    meas = SimpleNamespace(description=inp.description)
    engine = "on Dask" if use_dask else "in this process"
    cv = (f"; lambda chosen on held-out {result.fold_by}s ({result.n_folds} folds)"
          if result.cv_error.size else "")  # fmt: skip
    head = summary(fitted, report, meas, out)
    if result.cv_error.size:  # the single-image wording; here the folds may be whole frames
        head = head.replace("(auto, held-out pixels)", f"(auto, held-out {result.fold_by}s)")
    print(
        head + f" Multi-frame: {n} frames ({result.n_rows:,} rows), {result.choice.mode} mode "
        f"{engine} because {result.choice.reason}{cv}."
    )
    if getattr(args, "video", None):  # no report follows a video fit: its verdict here
        print(video_verdict(fitted, frames, Path(args.video))[1])
    if report.warnings():
        print(f"Note: {report.warnings()}.")
    return implausible_exit(report, out, spatial_hint(report, args))


def session_basis(frames) -> str:
    """The multi-frame default when no --basis is given: ``auto`` (`frames_basis`: hats in
    theta_d, `WIDE_THETA_D_BASIS`) when the frames reach grazing theta_d (`theta_d_reach` >=
    `GRAZING_THETA_D_DEG`, e.g. the default bench's LEDs behind the object), which a cos(2 b
    theta_d) series cannot follow up a Fresnel rise; else `DEFAULT_BASIS`, which extrapolates
    smoothly past the theta_d the frames saw. Not for a video: its few environment-lit frames
    reach grazing theta_d too, but the theta_d hats fitted the six-frame simulated clip 6.2%
    off under a novel map where `DEFAULT_BASIS` reads 3.6% (tests/test_video.py)."""
    if len(frames) >= 2 and theta_d_reach(frames) >= GRAZING_THETA_D_DEG:
        return "auto"
    return DEFAULT_BASIS


def video_verdict(fitted, frames, video: Path) -> tuple[str, str]:
    """The verdict of a video fit (`rig.pipeline.verdict`): its frames' per-frame median error
    and, beside a simulated clip's ``truth/scene.json``, its error under the report's maps."""
    folder = video if video.is_dir() else video.parent
    novel = truth_errors(fitted, folder / "truth" / "scene.json", VERDICT_ENVIRONMENTS)
    return fit_verdict(frame_errors(fitted, frames).median, novel)


# ---------------------------------------------------------------------------------------------
# rig reconstruct


def reconstruct(args: argparse.Namespace) -> int:
    """``rig reconstruct``: fit the one input source the options name (``--image`` with
    ``--normals`` and ``--env``, ``--session``, ``--video``) and save the BRDF file; the exit code."""
    chosen = [name for name, (wanted, _) in FRAME_SOURCES.items() if wanted(args)]
    if args.image is not None:
        chosen.insert(0, "image")
    if not chosen:
        raise ConfigError(
            "reconstruct: no input given; use --image with --normals and --env, "
            "--session NAME, or --video V with --normals and --probe"
        )
    if len(chosen) > 1:
        raise ConfigError(f"reconstruct: give one input source, not {', '.join(chosen)}")
    if getattr(args, "response", None) and chosen != ["video"]:
        raise ConfigError(
            f"reconstruct: --response applies to --video only; --{chosen[0]} frames are "
            "linear already (an imported session's response was applied by `rig session "
            "import --response`)"
        )
    if args.out is None:
        if chosen != ["session"]:
            raise ConfigError(
                f"reconstruct: --{chosen[0]} needs --out FILE.npz (the BRDF file to write); "
                f"only --session has a default (<session>/{SESSION_BRDF})"
            )
        args.out = str(sessions_dir(args) / args.session / SESSION_BRDF)
    if args.pixels is None:
        args.pixels = DEFAULT_PIXELS if chosen == ["image"] else DEFAULT_FRAME_PIXELS
    if args.spatial != "off" and chosen != ["session"]:
        raise ConfigError("reconstruct: --spatial needs --session (per-pixel maps of its views)")
    if chosen == ["image"]:
        return reconstruct_image(args)
    inp = FRAME_SOURCES[chosen[0]][1](args)
    return fit_frames_and_save(inp, args)


def reconstruct_image(args: argparse.Namespace) -> int:
    """The single-image fit: --image, --normals, --env -> the BRDF file; the exit code."""
    chosen = [name for name, (wanted, _) in SOURCES.items() if wanted(args)]
    if not chosen:
        raise ConfigError("reconstruct: no input given; use --image with --normals and --env")
    if len(chosen) > 1:
        raise ConfigError(f"reconstruct: give one input source, not {', '.join(chosen)}")
    if chosen == ["images"] and (args.normals is None or args.env is None):
        raise ConfigError("reconstruct: --image needs --normals and --env")
    meas = SOURCES[chosen[0]][1](args)
    return fit_and_save(meas, args)


__all__ = [
    "fit_and_save",
    "fit_frames_and_save",
    "fit_lighting",
    "implausible_exit",
    "lambda_arg",
    "parse_basis_params",
    "reconstruct",
    "reconstruct_image",
    "session_basis",
    "summary",
]
