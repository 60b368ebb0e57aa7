"""`rig reconstruct`, `rig render`, `rig brdf export|plot`: the sparse BRDF fit at the command line.

``rig reconstruct`` is split so that other input sources plug in: an input function turns the
arguments into `Measurements` (`measurements_from_images` reads --image/--normals/--env); the
rest (fit, plausibility, summary, save) is `fit_and_save`, shared by every source.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reconstruct.colourspace import ALIASES, SPACES, canonical_space
from rig.errors import ConfigError, InputError

DEFAULT_ENV_HEIGHT = 64
#: --pixels default: every object pixel when that costs little (`reconstruct.pixelbudget`)
DEFAULT_PIXELS = None
#: relative RMSE the merged environment quadrature may add to the fit's system-matrix rows
#: (on the 512 x 512 benchmark sphere under sunny: 710 of 8192 terms, the novel-lighting error
#: no worse than the full quadrature's; docs/benchmarks.md, issue 14)
QUADRATURE_TOLERANCE = 5e-3
#: `rig brdf export`: sphere (pixels) and environment height of the novel-lighting error
EXPORT_SPHERE_SIZE = 48
EXPORT_ENV_HEIGHT = 32


@dataclass(frozen=True, eq=False)
class Measurements:
    """What the fit needs: masked pixels b (P, 3), world normals (P, 3), views (P, 3) or None
    (orthographic), the lighting (Environment / PointLights) and a description for the summary
    and the file's settings."""

    b: np.ndarray
    normals: np.ndarray
    views: np.ndarray | None
    lighting: object
    description: dict = field(default_factory=dict)
    colour_space: str = "linear-sRGB"


# ---------------------------------------------------------------------------------------------
# reading inputs


def _read_rgb(path: str, what: str, *, with_space: bool = False):
    """An (H, W, 3) EXR; with ``with_space`` also its declared linear RGB space (the ``rig:space``
    attribute `rig process` and `rig calibrate` write) or None."""
    from capture.exr import read_exr

    arr, meta = read_exr(path, with_metadata=True)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{path}: {what} has shape {arr.shape}; expected (H, W, 3) RGB")
    if not with_space:
        return arr
    space = meta.get("rig:space")
    if space is not None:
        try:
            space = canonical_space(json.loads(space), who=f"{path}: rig:space")
        except ValueError:
            space = canonical_space(space, who=f"{path}: rig:space")
    return arr, space


def input_space(args: argparse.Namespace, declared: dict[str, str | None]) -> str:
    """The linear RGB space of the inputs: ``--space`` if given, else what the files declare
    (they must agree), else linear sRGB."""
    given = {k: v for k, v in declared.items() if v is not None}
    if getattr(args, "space", None):
        space = canonical_space(args.space, who="--space")
        for path, v in given.items():
            if v != space:
                raise ConfigError(
                    f"--space {space}: {path} declares {v}; convert it or pass --space {v}"
                )
        return space
    if len(set(given.values())) > 1:
        raise ConfigError(
            "reconstruct: the inputs declare different colour spaces ("
            + ", ".join(f"{p}: {v}" for p, v in given.items())
            + "); they must be in one space"
        )
    return next(iter(given.values()), "linear-sRGB")


def camera_views(path: str | None, mask: np.ndarray) -> np.ndarray | None:
    """World view directions (P, 3) of the masked pixels toward a calibrated camera
    (``--camera calibration/camera.json``), or None (orthographic) without one."""
    if path is None:
        return None
    from calibrate.io import read_camera
    from capture.video import _pixel_views

    camera, _ = read_camera(path)
    if tuple(camera.image_size) != (mask.shape[1], mask.shape[0]):
        raise InputError(
            f"{path}: the camera's image is {camera.image_size[0]}x{camera.image_size[1]} but the "
            f"normal map is {mask.shape[1]}x{mask.shape[0]}; they must match"
        )
    return _pixel_views(camera, mask)


def read_environment(path: str, height: int | None):
    """An `Environment` from a lat-long EXR, downsampled (energy preserving) to ``height``."""
    from reconstruct.envmap import Environment

    arr = _read_rgb(path, "environment map")
    try:
        env = Environment(arr)
        if height is not None and height < env.height:
            env = env.downsample(height)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
    return env


#: a radiance below -NEGATIVE_FRACTION x the image's 99th percentile is not noise: an HDR merge's
#: noise in the darkest pixels is ~1e-5 of its bright ones (read noise over a bracket of 16x)
NEGATIVE_FRACTION = 0.01
#: the share of object pixel values that may be that negative (dead pixels: up to ~1e-4)
MAX_NEGATIVE_SHARE = 1e-4


def check_radiance(values: np.ndarray, what: str) -> None:
    """Refuse object pixel radiances no camera measures (InputError with the pixel counts): more
    than MAX_NEGATIVE_SHARE of them below -NEGATIVE_FRACTION x the 99th percentile of their
    magnitude (negative beyond noise), or none above 0 (an all-black image)."""
    v = np.asarray(values, float).reshape(-1)
    floor = NEGATIVE_FRACTION * np.percentile(np.abs(v), 99)
    below = int(np.count_nonzero(v < -floor))
    if below > MAX_NEGATIVE_SHARE * v.size:
        raise InputError(
            f"{what}: negative radiance beyond noise: {below} of {v.size} object pixel values "
            f"are below -{floor:.3g} ({NEGATIVE_FRACTION:g} of the 99th percentile of their "
            f"magnitude; at most {MAX_NEGATIVE_SHARE * v.size:.0f} allowed); radiance is never "
            "negative: check how the image was made"
        )
    if not np.any(v > 0):
        raise InputError(
            f"{what}: all-black: none of its {v.size} object pixel values is above 0; "
            "nothing was measured"
        )


def measurements_from_images(args: argparse.Namespace) -> Measurements:
    """--image, --normals, --env -> Measurements (every check names the file at fault)."""
    from reconstruct.fit import flatten_measurements

    image, image_space = _read_rgb(args.image, "image", with_space=True)
    normals = _read_rgb(args.normals, "normal map")
    if image.shape != normals.shape:
        raise InputError(
            f"{args.image}: image is {image.shape[1]}x{image.shape[0]} but normal map "
            f"{args.normals} is {normals.shape[1]}x{normals.shape[0]}; they must match"
        )
    if not np.all(np.isfinite(normals)):
        raise InputError(f"{args.normals}: normal map contains NaN or infinite values")
    env = read_environment(args.env, args.env_height)
    _, env_space = _read_rgb(args.env, "environment map", with_space=True)
    space = input_space(args, {args.image: image_space, args.env: env_space})
    try:
        b, n, _, _ = flatten_measurements(image, normals)
    except InputError as exc:
        culprit = args.image if str(exc).startswith("image") else args.normals
        raise InputError(f"{culprit}: {exc}") from exc
    check_radiance(b, f"{args.image}: image")
    views = camera_views(args.camera, np.linalg.norm(normals, axis=2) >= 0.5)
    desc = {
        "source": "images",
        "image": str(args.image),
        "normals": str(args.normals),
        "env": str(args.env),
        "env_size": [env.height, env.width],
        "image_size": [image.shape[0], image.shape[1]],
        "camera": None if args.camera is None else str(args.camera),
        "colour_space": space,
    }
    return Measurements(b, n, views, env, desc, space)


#: input sources of `rig reconstruct`: name -> (is it requested?, reader)
SOURCES: dict[str, tuple[Callable[[argparse.Namespace], bool], Callable]] = {
    "images": (lambda a: a.image is not None, measurements_from_images),
}


# ---------------------------------------------------------------------------------------------
# progress


_STAGES = {"assemble": "system matrix", "lambda": "lambda (held out)", "solve": "SpaRSA"}


class _Bars:
    """tqdm bars (stderr) per stage, fed by the fit's progress(stage, advance, total) hook."""

    def __init__(self, mode: str = "auto"):
        self.bars: dict = {}
        self.mode = mode

    def __call__(self, stage: str, advance: int, total: int) -> None:
        from rig.progress import progress_bar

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
# rig reconstruct


def _parse_basis_params(items: list[str] | None) -> dict:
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


def _lambda_arg(text: str):
    from reconstruct.sparsa import parse_lambda

    kind, value = parse_lambda(text)
    return text if kind != "abs" else value


def fit_and_save(meas: Measurements, args: argparse.Namespace) -> int:
    """Fit, check plausibility, print the summary paragraph and save the BRDF file."""
    from reconstruct.bases import make_basis
    from reconstruct.brdffile import save_brdf
    from reconstruct.fit import SINGLE_IMAGE_BASIS, FittedBRDF, fit_brdf
    from reconstruct.pixelbudget import fit_pixels
    from reconstruct.plausibility import plausibility

    name = SINGLE_IMAGE_BASIS if args.basis in (None, "auto") else args.basis
    basis = make_basis(name, **_parse_basis_params(args.basis_param))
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
            lam=_lambda_arg(args.lam), pixels=pixels, rng=args.seed,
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
    print(_summary(fitted, report, meas, out))
    return implausible_exit(report, out)


def fit_lighting(meas: Measurements, basis) -> tuple[object, dict | None]:
    """The lighting the fit assembles with: an environment's quadrature with dim texels merged
    while the system-matrix rows stay within `QUADRATURE_TOLERANCE` (measured on sample pixels:
    `reconstruct.quadrature.merged_for_rows`), and the record of that choice; any other
    lighting as it is (None)."""
    from reconstruct.envmap import Environment
    from reconstruct.quadrature import merged_for_rows

    if not isinstance(meas.lighting, Environment):
        return meas.lighting, None
    return merged_for_rows(basis, meas.normals, meas.views, meas.lighting, QUADRATURE_TOLERANCE)


def _map_rows(meas: Measurements, basis):
    """(assembly through a reflectance map of rows over normals, a dict its report goes into)
    for an orthographic view under an environment with enough pixels, else (None, {})."""
    from dataclasses import asdict

    from reconstruct.envmap import Environment
    from reconstruct.fastrender import SAFETY, assemble_by_map
    from reconstruct.render import MAP_MIN_PIXELS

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


def _summary(fitted, report, meas: Measurements, out: Path) -> str:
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
        f"{report.max_albedo:.3f} ({'energy conserving' if report.energy_conserving else 'gains energy'}); "
        f"{'plausible' if report.plausible else 'NOT PLAUSIBLE'}. Wrote {out}."
    )


def implausible_exit(report, out: Path) -> int:
    """0 when the fit is plausible; else one clear message on stderr and 1 (the file is kept
    for inspection: nothing is lost)."""
    if report.plausible:
        return 0
    print(
        f"rig reconstruct: the fitted BRDF is not physically plausible: {report.problems()}. "
        f"It was written to {out} for inspection; check that the input is linear radiance in "
        "the lighting's units, the normals and the lighting, or capture more views or lights",
        file=sys.stderr,
    )
    return 1


def cmd_reconstruct(args: argparse.Namespace) -> int:
    chosen = [name for name, (wanted, _) in SOURCES.items() if wanted(args)]
    if not chosen:
        raise ConfigError("reconstruct: no input given; use --image with --normals and --env")
    if len(chosen) > 1:
        raise ConfigError(f"reconstruct: give one input source, not {', '.join(chosen)}")
    if chosen == ["images"] and (args.normals is None or args.env is None):
        raise ConfigError("reconstruct: --image needs --normals and --env")
    meas = SOURCES[chosen[0]][1](args)
    return fit_and_save(meas, args)


# ---------------------------------------------------------------------------------------------
# rig render / rig brdf


def load_any_brdf(path: str):
    """A BRDF from a rig `.npz` file or a MERL `.binary`."""
    from reconstruct.brdffile import load_brdf
    from reconstruct.merl import read_merl

    p = Path(path)
    if p.suffix == ".npz":
        return load_brdf(p)
    if p.suffix == ".binary":
        return read_merl(p)
    raise InputError(f"{path}: unknown BRDF file type {p.suffix!r}; expected .npz or .binary")


def cmd_render(args: argparse.Namespace) -> int:
    from capture.exr import write_exr
    from reconstruct.render import render_report
    from rig.progress import progress_bar

    brdf = load_any_brdf(args.brdf)
    normals = _read_rgb(args.normals, "normal map")
    if not np.all(np.isfinite(normals)):
        raise InputError(f"{args.normals}: normal map contains NaN or infinite values")
    mask = np.linalg.norm(normals, axis=-1) >= 0.5
    if not mask.any():
        raise InputError(f"{args.normals}: the mask is empty (no normal has length >= 0.5)")
    env = read_environment(args.env, args.env_height)
    _, env_space = _read_rgb(args.env, "environment map", with_space=True)
    space = input_space(args, {args.env: env_space})
    if hasattr(brdf, "in_space"):  # a rig BRDF in its own space; MERL tables are linear sRGB
        brdf = brdf.in_space(space)
    elif space != "linear-sRGB":
        from reconstruct.colourspace import rgb_matrix

        brdf = _Converted(brdf, rgb_matrix("linear-sRGB", space))
    views = None
    if args.camera is not None:
        views = np.zeros(normals.shape)
        views[mask] = camera_views(args.camera, mask)
    from rig.commands.spatial import render_spatial_file

    image = render_spatial_file(args, normals, env, views, space)  # None: no maps
    how = "spatially varying: a sum of per-component renders"
    if image is None:
        with progress_bar(mode=args.progress, total=int(mask.sum()), desc="render",
                          unit="px") as bar:  # fmt: skip
            image, report = render_report(brdf, normals, env, views, progress=bar.update)
        how = "exact per pixel" if report is None else report.reason
    meta = {"rig:brdf": json.dumps(str(args.brdf)), "rig:env": json.dumps(str(args.env)),
            "rig:space": json.dumps(space),
            "rig:camera": json.dumps(None if args.camera is None else str(args.camera))}  # fmt: skip
    write_exr(args.out, image.astype(np.float32), meta)
    view = "perspective views of " + args.camera if args.camera else "orthographic views"
    print(f"Rendered {args.brdf} on {args.normals} under {args.env} ({space}, {view}; {how}); "
          f"wrote {args.out}.")  # fmt: skip
    return 0


class _Converted:
    """A BRDF whose RGB values are mapped by a 3 x 3 matrix (a MERL table into another space)."""

    def __init__(self, brdf, matrix: np.ndarray):
        self.brdf, self.matrix = brdf, np.asarray(matrix, float)

    def eval(self, wi, wo):
        return np.asarray(self.brdf.eval(wi, wo)) @ self.matrix.T


def cmd_export(args: argparse.Namespace) -> int:
    from rig.exporters import FORMATS

    if args.format not in FORMATS:
        raise ConfigError(
            f"brdf export: format {args.format!r} is unknown; valid formats: {', '.join(FORMATS)}"
        )
    if args.format == "merl":
        from reconstruct.brdffile import export_merl, load_brdf

        export_merl(load_brdf(args.brdf), args.out)
        print(f"Exported {args.brdf} as MERL .binary to {args.out}.")
        return 0
    from reconstruct.principled import environment_errors, project_principled
    from rig.exporters import TEXTURE_FORMATS, write_material
    from rig.report.session_report import NOVEL_ENVIRONMENTS
    from sim.environments import make_environment

    brdf = load_any_brdf(args.brdf)
    print(f"Projecting {args.brdf} onto the principled model ...", file=sys.stderr)
    fit = project_principled(brdf)
    envs = {k: make_environment(k, height=EXPORT_ENV_HEIGHT, seed=0) for k in NOVEL_ENVIRONMENTS}
    errors = environment_errors(brdf, fit.material, envs, size=EXPORT_SPHERE_SIZE)
    texture = None
    if args.format in TEXTURE_FORMATS:
        from rig.exporters.texture import spatial_albedo_texture

        texture = spatial_albedo_texture(args.brdf, args.calibration)
    out = write_material(fit.material, args.format, args.out, name=args.name, texture=texture)
    for key, value in fit.material.params().items():
        text = ", ".join(f"{v:.4g}" for v in value) if isinstance(value, list) else f"{value:.4g}"
        print(f"  {key} = {text}")
    if texture is not None:
        print(f"  base_color written as a texture {texture.albedo.shape[1]}x"
              f"{texture.albedo.shape[0]} (the value above is the pixel average): "
              f"{texture.source}")  # fmt: skip
    novel = ", ".join(f"{k} {v:.2%}" for k, v in errors.items())
    print(f"Projection error: {fit.hemisphere_rel_rmse:.2%} (rho cos over the hemisphere); "
          f"sphere renders under {novel}.")  # fmt: skip
    print(f"Exported {args.brdf} as {args.format} ({fit.colour_space}) to {out}.")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    brdf = load_any_brdf(args.brdf)
    plot_brdf(brdf, args.out, title=Path(args.brdf).name, size=args.size)
    print(f"Plotted {args.brdf} to {args.out}.")
    return 0


def plot_brdf(brdf, out: str | Path, *, title: str = "", size: int = 64) -> Path:
    """A one-page figure: theta_h and theta_d slices, polar lobes in the plane of incidence at
    several incidence angles, and spheres rendered under two environments (tone-mapped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reconstruct.frames import from_spherical, half_diff_to_io
    from reconstruct.render import render, render_sphere_normals
    from sim.environments import make_environment

    if hasattr(brdf, "in_space"):  # slices and spheres in linear sRGB, the maps' space
        brdf = brdf.in_space("linear-sRGB")
    fig, ax = plt.subplots(2, 3, figsize=(13, 8))
    th = np.radians(np.linspace(0, 89.5, 180))
    for td_deg in (5, 30, 60):
        wi, wo = half_diff_to_io(th, np.radians(td_deg), np.pi / 2)
        rho = brdf.eval(wi, wo)
        ax[0, 0].semilogy(np.degrees(th), np.clip(rho[:, 1], 1e-4, None), label=f"θd={td_deg}°")
    ax[0, 0].set(xlabel="θh (deg)", ylabel="ρ green (1/sr)", title="θh slices (φd = 90°)")
    ax[0, 0].legend()
    td = np.radians(np.linspace(0, 89.5, 180))
    for th_deg in (0, 10, 30):
        wi, wo = half_diff_to_io(np.radians(th_deg), td, np.pi / 2)
        rho = brdf.eval(wi, wo)
        ax[0, 1].semilogy(np.degrees(td), np.clip(rho[:, 1], 1e-4, None), label=f"θh={th_deg}°")
    ax[0, 1].set(xlabel="θd (deg)", ylabel="ρ green (1/sr)", title="θd slices (φd = 90°)")
    seen = (getattr(brdf, "settings", None) or {}).get("coverage", {}).get("theta_d_observed_deg")
    if seen:  # the file records what its rows observed: the rest is extrapolated (issue 22)
        ax[0, 1].axvspan(seen[1], 90, color="0.88", label="extrapolated (θd not observed)")
    ax[0, 1].legend()
    polar = fig.add_subplot(2, 3, 3, projection="polar")
    ax[0, 2].remove()
    ang = np.radians(np.linspace(-89, 89, 357))
    for inc in (0, 30, 60):
        wi = from_spherical(np.radians(inc), np.pi)
        wo = from_spherical(np.abs(ang), np.where(ang >= 0, 0.0, np.pi))
        rho = brdf.eval(np.broadcast_to(wi, wo.shape), wo)[:, 1] * np.cos(ang)
        polar.plot(ang, np.clip(rho, 0, None), label=f"θi={inc}°")
    polar.set_thetamin(-90)
    polar.set_thetamax(90)
    polar.set_theta_zero_location("N")
    polar.set_title("lobes ρ cos θo, plane of incidence")
    polar.legend(loc="lower right", fontsize=7)
    normals = render_sphere_normals(size)
    for k, name in enumerate(("studio", "sunset")):
        img = render(brdf, normals, make_environment(name, height=32, seed=0))
        ax[1, k].imshow(_tonemap(img))
        ax[1, k].set(title=f"sphere under {name!r} (linear sRGB)", xticks=[], yticks=[])
    ax[1, 2].axis("off")
    fig.suptitle(f"{title} (rho in 1/sr, linear sRGB)" if title else "rho in 1/sr, linear sRGB")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _tonemap(img: np.ndarray) -> np.ndarray:
    x = np.clip(img, 0.0, None)
    x = x / (1.0 + x)
    return np.clip(np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055), 0, 1)


# ---------------------------------------------------------------------------------------------
# parsers


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return v


def _env_height(text: str) -> int:
    v = _positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: the environment height must be >= 2")
    return v


def register(subparsers) -> None:
    from reconstruct.bases import BASES, DEFAULT_BASIS
    from rig.progress import add_progress_option

    p = subparsers.add_parser(
        "reconstruct", help="fit a sparse BRDF to an image with known normals and lighting"
    )
    p.add_argument("--image", help="linear HDR image of the object (EXR, RGB)")
    p.add_argument("--normals", help="world-space normal map (EXR; length < 0.5 = background)")
    p.add_argument("--env", help="lat-long environment map that lit the image (EXR)")
    p.add_argument("--basis", default=None, choices=[*sorted(BASES), "auto"],
                   help="basis (default: principled_residual for --image, a fitted principled "
                   f"base + non-negative residual; {DEFAULT_BASIS} otherwise); auto: for "
                   "--session / --video the multi-frame default chosen by how widely the frames "
                   "observe theta_d, for --image the single-image default")  # fmt: skip
    p.add_argument("--basis-param", action="append", metavar="KEY=VALUE",
                   help="basis parameter (repeatable), e.g. n_theta_h=32")  # fmt: skip
    p.add_argument("--lambda", dest="lam", default="auto",
                   help="auto (held-out pixels), a number, or a fraction like 0.001max")  # fmt: skip
    p.add_argument("--pixels", type=_positive_int, default=DEFAULT_PIXELS,
                   help="random object pixels used in the fit (default: all when that costs "
                   "little, else as many as the budget allows, with the reason printed)")  # fmt: skip
    p.add_argument("--env-height", type=_env_height, default=DEFAULT_ENV_HEIGHT,
                   help=f"environment resolution of the fit (default {DEFAULT_ENV_HEIGHT})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="pixel sampling seed (default 0)")
    p.add_argument("--float32", action="store_true", help="assemble A in float32")
    p.add_argument("--out", required=True, help="BRDF file to write (.npz)")
    p.add_argument("--space", choices=[*SPACES, *ALIASES], help="linear RGB space of the image "
                   "and the map (default: their rig:space attribute, else linear-sRGB)")  # fmt: skip
    add_progress_option(p)
    p.set_defaults(func=cmd_reconstruct)
    from rig.commands.reconstruct_sources import install  # --session / --video

    install(p, cmd_reconstruct)

    r = subparsers.add_parser("render", help="render a BRDF on a normal map under an environment")
    r.add_argument("--brdf", required=True, help="rig BRDF file (.npz) or MERL .binary")
    r.add_argument("--normals", required=True, help="world-space normal map (EXR)")
    r.add_argument("--env", required=True, help="lat-long environment map (EXR)")
    r.add_argument("--env-height", type=_env_height, default=DEFAULT_ENV_HEIGHT,
                   help=f"environment resolution (default {DEFAULT_ENV_HEIGHT})")  # fmt: skip
    r.add_argument("--out", required=True, help="image to write (EXR)")
    r.add_argument("--view", type=float, help="a spatially varying BRDF: the turntable angle "
                   "(deg) of the maps to use (default: the maps whose size is the normal map's)")  # fmt: skip
    r.add_argument("--camera", help="calibration/camera.json: perspective views from the "
                   "calibrated camera (default: the orthographic camera at +Z)")  # fmt: skip
    r.add_argument("--space", choices=[*SPACES, *ALIASES], help="linear RGB space of the "
                   "environment and the output (default: the map's rig:space, else linear-sRGB)")  # fmt: skip
    add_progress_option(r)
    r.set_defaults(func=cmd_render)

    b = subparsers.add_parser("brdf", help="BRDF files: export, plot")
    bs = b.add_subparsers(dest="brdf_command", metavar="ACTION", required=True)
    e = bs.add_parser("export", help="export a BRDF: principled fit (mtlx, gltf, usd, mitsuba, "
                      "pbrt) or tabulated (merl)")  # fmt: skip
    e.add_argument("brdf", help="rig BRDF file (.npz); or MERL .binary (principled formats)")
    e.add_argument("--format", default="merl",
                   help="mtlx (.mtlx), gltf (.glb/.gltf), usd (.usda), mitsuba (.xml), pbrt "
                   "(.pbrt) or merl (.binary; default)")  # fmt: skip
    e.add_argument("--out", required=True, help="file to write (suffix as the format says)")
    e.add_argument("--name", default="rig_material", help="material name in the file")
    e.add_argument("--calibration", metavar="DIR",
                   help="calibration folder of the session whose spatial maps the BRDF file "
                   "has (mitsuba, gltf: albedo texture; default <session>/calibration beside "
                   "<session>/reconstruct)")  # fmt: skip
    e.set_defaults(func=cmd_export)
    pl = bs.add_parser("plot", help="plot slices, lobes and rendered spheres of a BRDF")
    pl.add_argument("brdf", help="rig BRDF file (.npz) or MERL .binary")
    pl.add_argument("--out", required=True, help="image to write (.png)")
    pl.add_argument("--size", type=_positive_int, default=64, help="sphere size in pixels")
    pl.set_defaults(func=cmd_plot)


__all__ = [
    "SOURCES",
    "Measurements",
    "fit_and_save",
    "load_any_brdf",
    "measurements_from_images",
    "plot_brdf",
    "read_environment",
    "register",
]
