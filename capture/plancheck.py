"""`rig plan check`: what a capture plan will determine about a material, before capturing (issue 13).

The fit is linear (DESIGN.md section 3), so the plan's geometry alone (which pixels, seen from
where, lit from where) gives the system matrix of every frame it will capture. From it:

* `plan_frames`: the plan's frames as `reconstruct.multiframe.Frame` s without pixels: every
  group of a stills or video block that shows no calibration board and is lit by LEDs (near-field,
  at the bench's LED positions) or by the environment, at its turntable angle, on the object's
  expected normals (a sphere by default), with the bracket it is exposed at (the same groups
  `rig reconstruct --session` fits);
* `coverage`: where the observations fall in Rusinkiewicz (theta_h, theta_d, phi_d), weighted by
  the light each pair delivers, and how far theta_d reaches;
* `coefficient_variance`: the posterior variance of each basis coefficient of the regularised
  (ridge-prior) system with the sensor noise model, relative to its prior: ~1 = unobserved;
* `Evaluator.predict`: for reference materials (`REFERENCE_MATERIALS`), the frames are rendered
  by the true BRDF through the plan's own geometry, given the sensor's noise (one seeded draw at
  the plan's exposures, weighted by its inverse variance), fitted with the real fit's lasso
  (the same basis rule, penalty and non-negativity: x >= 0 for a basis of non-negative
  functions, else the penalty refit, at the lambda its held-out rule picks
  on the default plan, `PREDICTION_LAMBDA`, in Gram form and solved to a duality gap of
  `PREDICTION_TOL`; or `fit_frames` with the rule itself, ``solver='auto'``), rendered under
  novel environments and compared with the truth, unscaled. This captures the bias of what the
  plan leaves unobserved (filled in by the basis and the prior) as well as noise;
* `suggest`: one greedy experimental-design step over candidate LED positions, arcs of LEDs,
  turntable angles and environment frames: the candidates are screened by how much each reduces
  the predicted variance of the novel-lighting renders (Bayesian A-optimality on the fine theta_d
  basis, `design_basis`, with the sensor noise model: cheap), and the best few are checked by
  `Evaluator.predict` (the predicted gain, the mean over `SUGGESTION_DRAWS` noise draws) and
  ranked by it.

Speed (issue 22): BLAS on one thread (`check_plan_frames`); the rows of LED frames assembled in
one kernel pass and shared by frames of the same geometry (`RowCache.prefetch`); A^T W A per block
of frames (the plan, a candidate), the LED frames' stacked rows as one sparse matrix
(`Evaluator.block_normal_equations`).

Pure numpy (no files, no printing); `rig.pipeline.plancheck` runs it on a bench (`rig plan check`
at the edge). Novel-lighting error is relative RMSE over sphere pixels and channels,
||pred - truth|| / ||truth||.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import sparse
from scipy.linalg import cho_factor, cho_solve
from threadpoolctl import threadpool_limits

from capture.hdr import NoiseModel, bracket_information
from capture.plan import Expose, Plan, pattern_channels
from reconstruct.bases import HalfDiffBasis, HalfDiffThetaDBasis, make_basis
from reconstruct.brdf import make_brdf
from reconstruct.envmap import Environment, NearLights
from reconstruct.frames import half_diff, tangent_frame, to_local
from reconstruct.gram_lasso import lasso_gram
from reconstruct.kernels import halfdiff_rows_into
from reconstruct.multiframe import (
    DEFAULT_LAMBDA_GRID,
    GRAZING_THETA_D_DEG,
    WIDE_THETA_D_BASIS,
    Frame,
    assemble_rows,
    fit_frames,
    fold_rule,
    frames_basis,
)
from reconstruct.multiframe.fit import _penalty
from reconstruct.nonnegative import basis_samples, nonnegative_refit
from reconstruct.render import render, render_sphere_normals
from reconstruct.sparsa import Gram, parse_lambda, sparsa
from rig.errors import ConfigError, InputError

REFERENCE_MATERIALS: dict[str, tuple[str, dict]] = {
    "lambert": ("lambert", {"albedo": (0.7, 0.5, 0.3)}),
    "metal r=0.15": (
        "cook_torrance",
        {"specular": (0.95, 0.64, 0.54), "roughness": 0.15, "fresnel": "none"},
    ),
    "metal r=0.35": (
        "cook_torrance",
        {"specular": (0.95, 0.64, 0.54), "roughness": 0.35, "fresnel": "none"},
    ),
    "plastic r=0.1": (
        "cook_torrance",
        {"diffuse": (0.5, 0.1, 0.1), "specular": (0.04, 0.04, 0.04), "roughness": 0.1},
    ),
    "plastic r=0.3": (
        "cook_torrance",
        {"diffuse": (0.5, 0.1, 0.1), "specular": (0.04, 0.04, 0.04), "roughness": 0.3},
    ),
}
"""The reference materials (those of bench/bench_multiframe_accuracy.py): model and parameters
of `reconstruct.brdf.make_brdf`, linear sRGB, 1/sr."""
PREDICTION_ENVIRONMENTS = ("studio", "overcast")
"""Novel environments of the prediction (`sim.environments` presets; the bench's)."""
MISS_ERROR = 0.10
"""A plan is predicted to miss when a reference material's novel error exceeds this (the
report's warn level, `rig.report.session_report.NOVEL_ERROR_WARN`)."""
UNOBSERVED_VARIANCE = 0.5
"""A coefficient whose posterior variance is above this fraction of its prior is unobserved."""
WEAK_VARIANCE = 0.05
"""... and above this fraction, weakly determined (ill-conditioned)."""
POWER_FRACTION = 0.01
"""Coverage counts (pixel, light) pairs carrying >= this fraction of the frame's strongest pair."""
COVERAGE_BINS = (18, 18, 12)
"""(theta_h, theta_d, phi_d) bins of `coverage`: 5, 5 and 15 deg (phi_d folded to [0, 180])."""


@dataclass(frozen=True)
class Sensor:
    """The camera's noise in the units of the frames: ``noise`` (capture.hdr) in DN, and
    ``rate_per_radiance``: X per second (white levels / s, what `rig process` writes) per unit
    of scene radiance. Default: the simulated bench's sensor (sim/sensor.py: gain 0.5 DN/e-,
    read noise 4 e-, 2e6 e- per unit radiance and second, white - black = 15871 DN)."""

    noise: NoiseModel = field(default_factory=lambda: NoiseModel(0.5, 2.0, 15871.0))
    rate_per_radiance: float = 0.5 * 2.0e6 / 15871.0


@dataclass(frozen=True, eq=False)
class PlannedFrame:
    """One frame the plan will capture: its geometry as a `Frame` (pixels zero), the bracket
    it is exposed at (s) and the turntable angle (deg)."""

    frame: Frame
    exposures_s: tuple[float, ...]
    angle_deg: float


# -- the plan's frames ----------------------------------------------------------------------------


def rotation_y(angle_deg: float) -> np.ndarray:
    """R_y(angle) (3, 3): the turntable's rotation about +Y (world <- object)."""
    a = math.radians(float(angle_deg))
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def sphere_pixels(size: int = 48, pixels: int | None = 800, seed: int = 0) -> np.ndarray:
    """World normals (P, 3) of a sphere filling an orthographic ``size`` image (the default
    object), ``pixels`` of them drawn at random (seeded; None: all)."""
    n = render_sphere_normals(size)
    n = n[np.linalg.norm(n, axis=2) > 0.5]
    return subsample(n, pixels, seed)


def subsample(rows: np.ndarray, pixels: int | None, seed: int = 0) -> np.ndarray:
    """``pixels`` rows of ``rows`` drawn without replacement (seeded), in their order."""
    if pixels is None or pixels >= len(rows):
        return rows
    keep = np.sort(np.random.default_rng(seed).choice(len(rows), size=int(pixels), replace=False))
    return rows[keep]


def _groups(plan: Plan, channels: int) -> list[tuple[Expose, tuple[float, ...]]]:
    """(first Expose, bracket) of every exposure group, in plan order."""
    out: dict[str, tuple[Expose, list[float]]] = {}
    for e in plan.exposures(channels):
        out.setdefault(e.group, (e, []))[1].append(e.exposure_s)
    return [(e, tuple(ts)) for e, ts in out.values()]


def plan_frames(
    plan: Plan,
    led_positions: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    environment: Environment | None = None,
    led_irradiance: float = 1.0,
    object_radius_m: float = 0.09,
) -> list[PlannedFrame]:
    """The frames a plan captures that a multi-frame fit uses (see the module doc).

    led_positions (K, 3) m, world frame; normals (P, 3) world unit normals of the object at
    turntable angle 0 seen by the orthographic camera at +Z (default: `sphere_pixels`); at angle
    a they are turned by R_y(a) and only those facing the camera are kept (exact for a sphere,
    whose image is the same at every angle: it is not turned); environment the lighting of
    ``environment`` groups (world frame; required when the plan has any); led_irradiance the
    irradiance (frame units) an LED gives at 1 m; surface points are object_radius_m x normal.
    """
    pos = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    channels = len(pos)
    n0 = sphere_pixels() if normals is None else np.asarray(normals, dtype=float)
    if n0.ndim != 2 or n0.shape[1] != 3 or len(n0) == 0:
        raise InputError(f"plan check: normals {n0.shape} must be (P, 3) unit vectors, P >= 1")
    is_sphere = normals is None
    out: list[PlannedFrame] = []
    for e, bracket in _groups(plan, channels):
        if e.board_view is not None or e.lights == "off":
            continue
        if e.lights == "environment":
            if environment is None:
                raise ConfigError(
                    f"plan check: group {e.group!r} is lit by the environment; give the "
                    "environment (--environment NAME or E.exr)"
                )
            lighting, kind = environment, "environment"
        else:
            idx = list(pattern_channels(e.lights, channels))
            d2 = np.sum(pos[idx] ** 2, axis=1)
            irr = np.repeat((led_irradiance / d2)[:, None], 3, axis=1)
            lighting, kind = NearLights(pos[idx], irr, np.zeros(3)), "leds"
        n = n0
        if not is_sphere and e.angle_deg != 0.0:
            n = n0 @ rotation_y(e.angle_deg).T
            n = n[n[:, 2] > 0]
            if len(n) == 0:
                continue
        fr = Frame(
            np.zeros((len(n), 3)),
            n,
            lighting,
            name=e.group,
            kind=kind,
            points=object_radius_m * n if kind == "leds" else None,
        )
        out.append(PlannedFrame(fr, bracket, e.angle_deg))
    if not out:
        raise InputError(
            f"plan check: plan {plan.name!r} has no frame a fit can use (every group shows the "
            "calibration board or has the lights off); add LED or environment groups"
        )
    return out


def frames_of(planned: Sequence[PlannedFrame]) -> list[Frame]:
    return [p.frame for p in planned]


# -- coverage -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Coverage:
    """Observed light per (theta_h, theta_d, phi_d) bin (`COVERAGE_BINS`, degrees, phi_d folded
    to [0, 180]): ``histogram`` (H, D, F) sums of the irradiance x cos of the pairs that carry
    >= `POWER_FRACTION` of their frame's strongest; ``edges_deg`` the three bin edges;
    ``theta_d_max_deg`` the largest theta_d of such a pair; ``pairs`` how many there were."""

    histogram: np.ndarray
    edges_deg: tuple[np.ndarray, np.ndarray, np.ndarray]
    theta_d_max_deg: float
    pairs: int

    def fraction_above(self, theta_d_deg: float) -> float:
        """Fraction of the observed light at theta_d above ``theta_d_deg``."""
        centres = 0.5 * (self.edges_deg[1][1:] + self.edges_deg[1][:-1])
        total = float(self.histogram.sum())
        return float(self.histogram[:, centres > theta_d_deg].sum()) / total if total else 0.0

    def theta_h_theta_d(self) -> np.ndarray:
        """(H, D) observed light summed over phi_d (for plots)."""
        return self.histogram.sum(axis=2)


def pair_angles(normals, views, directions) -> tuple[np.ndarray, ...]:
    """Rusinkiewicz (theta_h, theta_d, phi_d) in degrees (phi_d folded to [0, 180]) and cos
    theta_i, for every pixel (P) and light direction: normals (P, 3), views (P, 3), directions
    (P, D, 3) or (D, 3) world unit vectors. Shapes (P, D)."""
    n = np.asarray(normals, dtype=float)
    v = np.broadcast_to(np.asarray(views, dtype=float), n.shape)
    d = np.asarray(directions, dtype=float)
    if d.ndim == 2:
        d = np.broadcast_to(d[None], (n.shape[0], *d.shape))
    tf = tangent_frame(n)
    wi = np.einsum("pij,pdj->pdi", tf, d)
    wo = np.broadcast_to(to_local(tf, v)[:, None, :], wi.shape)
    th, td, pd = half_diff(wi, wo)
    # phi_d and phi_d + 180 deg are the same pair for an isotropic, reciprocal BRDF (MERL)
    return np.degrees(th), np.degrees(td), np.mod(np.degrees(pd), 180.0), wi[..., 2]


def _frame_pairs(fr: Frame) -> tuple[np.ndarray, ...]:
    views = np.array([0.0, 0.0, 1.0]) if fr.views is None else fr.views
    if isinstance(fr.lighting, NearLights):
        dirs, irr = fr.lighting.at(fr.points)
        power = irr.mean(axis=2)
    else:
        dirs, power = fr.lighting.directions, fr.lighting.weighted.mean(axis=1)[None, :]
    th, td, pd, ci = pair_angles(fr.normals, views, dirs)
    co = (
        fr.normals @ np.array([0.0, 0.0, 1.0])
        if fr.views is None
        else np.sum(fr.normals * fr.views, axis=1)
    )
    w = np.clip(ci, 0.0, None) * power * (co > 0)[:, None]
    return th, td, pd, w


def coverage(frames: Sequence[Frame]) -> Coverage:
    """`Coverage` of the frames' (pixel, light) pairs."""
    edges = (
        np.linspace(0, 90, COVERAGE_BINS[0] + 1),
        np.linspace(0, 90, COVERAGE_BINS[1] + 1),
        np.linspace(0, 180, COVERAGE_BINS[2] + 1),
    )
    hist = np.zeros(COVERAGE_BINS)
    td_max, pairs = 0.0, 0
    seen: dict[tuple, tuple] = {}  # frames of the same geometry count alike, computed once
    for fr in frames:
        sig = frame_signature(fr)
        if sig not in seen:
            th, td, pd, w = _frame_pairs(fr)
            keep = w >= POWER_FRACTION * w.max() if w.max() > 0 else np.zeros(w.shape, bool)
            if not keep.any():
                seen[sig] = (0.0, 0.0, 0)
                continue
            sample = np.stack([th[keep], td[keep], pd[keep]], axis=1)
            seen[sig] = (
                np.histogramdd(sample, bins=edges, weights=w[keep])[0],
                float(td[keep].max()),
                int(keep.sum()),
            )
        h, t, n = seen[sig]
        hist += h
        td_max = max(td_max, t)
        pairs += n
    return Coverage(hist, edges, td_max, pairs)


def frame_signature(fr: Frame) -> tuple:
    """What a frame's rows and coverage depend on: its LEDs' positions and irradiance (or the
    lighting object), normals, views and surface points (two frames with equal signatures have
    equal rows)."""
    lit = fr.lighting
    light = (
        ("leds", lit.positions.tobytes(), lit.irradiance.tobytes(), lit.reference.tobytes())
        if isinstance(lit, NearLights)
        else ("object", id(lit))
    )
    arrays = [None if a is None else (a.shape, a.tobytes()) for a in (fr.views, fr.points)]
    return (light, fr.normals.shape, fr.normals.tobytes(), *arrays)


def _threads() -> int:
    """Threads of the compiled row kernel: the usable cores (at most 4)."""
    try:
        return max(1, min(4, len(os.sched_getaffinity(0))))
    except AttributeError:  # not on Linux
        return max(1, min(4, os.cpu_count() or 1))


# -- the system's conditioning --------------------------------------------------------------------


class RowCache:
    """Assembled rows per (basis, lighting, normals) reused across fits of the same geometry (the
    ``assemble`` hook of `fit_frames`): A depends on the plan, not on the material."""

    def __init__(self) -> None:
        self.rows: dict[tuple, np.ndarray] = {}

    def __call__(self, basis, normals, views, lighting, **kw) -> np.ndarray:
        key = (
            basis.name,
            tuple(sorted(basis.params.items())),
            id(lighting),
            normals.__array_interface__["data"][0],
            normals.shape,
            kw.get("dtype"),
        )
        if key not in self.rows:  # the value holds the keyed objects, so their ids stay theirs
            A = assemble_rows(basis, normals, views, lighting, **kw)
            self.rows[key] = (lighting, normals, A)
        return self.rows[key][2]

    def key(self, basis, fr: Frame) -> tuple:
        return (
            basis.name,
            tuple(sorted(basis.params.items())),
            id(fr.lighting),
            fr.normals.__array_interface__["data"][0],
            fr.normals.shape,
            np.float64,
        )

    def prefetch(self, basis, frames: Sequence[Frame]) -> None:
        """`_prefetch`, with frames of the same geometry (`frame_signature`: the turned
        sphere's LED frames are those at angle 0) sharing one array of rows."""
        first: dict[tuple, Frame] = {}
        for fr in frames:
            first.setdefault(frame_signature(fr), fr)
        self._prefetch(basis, list(first.values()))
        for fr in frames:
            k, src = self.key(basis, fr), first[frame_signature(fr)]
            if k not in self.rows and self.key(basis, src) in self.rows:
                self.rows[k] = (fr.lighting, fr.normals, self.rows[self.key(basis, src)][2])

    def _prefetch(self, basis, frames: Sequence[Frame]) -> None:
        """Assemble the rows (float64) of every LED frame of ``frames`` not yet cached in one
        pass of the compiled ``halfdiff`` kernel (the frames' pixels stacked, each with its own
        lights): the same rows as one `assemble_rows` call per frame, without a thread pool and
        the input checks per frame (48 frames of 800 pixels: 1.8 s -> 0.1 s under load). Other
        bases and lightings are left to `__call__`."""
        if not isinstance(basis, (HalfDiffBasis, HalfDiffThetaDBasis)):
            return
        todo: dict[tuple, Frame] = {}
        for fr in frames:
            k = self.key(basis, fr)
            if isinstance(fr.lighting, NearLights) and fr.points is not None and k not in self.rows:
                todo.setdefault(k, fr)
        by_lights: dict[int, list[tuple[tuple, Frame]]] = {}
        for k, fr in todo.items():
            by_lights.setdefault(len(fr.lighting.positions), []).append((k, fr))
        for group in by_lights.values():
            ns, vs, ds, ws = [], [], [], []
            for _, fr in group:  # what reconstruct.system's input preparation does per frame
                n = np.asarray(fr.normals, dtype=float)
                n = n / np.linalg.norm(n, axis=1)[:, None]
                if fr.views is None:
                    v = np.broadcast_to(np.array([0.0, 0.0, 1.0]), n.shape)
                else:
                    v = np.asarray(fr.views, dtype=float)
                    v = v / np.linalg.norm(v, axis=1, keepdims=True)
                d, w = fr.lighting.at(np.asarray(fr.points, dtype=float))
                ns.append(n), vs.append(v), ds.append(d), ws.append(w)
            n, v = np.concatenate(ns), np.concatenate(vs)
            d, w = np.concatenate(ds), np.concatenate(ws)
            out = np.zeros((w.shape[2], len(n), int(basis.n_functions)))
            bounds = np.linspace(0, len(n), _threads() + 1).astype(int)

            def block(i, n=n, v=v, d=d, w=w, out=out, bounds=bounds):
                sl = slice(bounds[i], bounds[i + 1])
                part = np.zeros((out.shape[0], sl.stop - sl.start, out.shape[2]))
                halfdiff_rows_into(tangent_frame(n[sl]), v[sl], d[sl], w[sl], basis, part)
                out[:, sl] = part

            with ThreadPoolExecutor(len(bounds) - 1) as pool:  # the kernel releases the GIL
                list(pool.map(block, range(len(bounds) - 1)))
            start = 0
            for k, fr in group:
                stop = start + fr.n_pixels
                self.rows[k] = (fr.lighting, fr.normals, out[:, start:stop])
                start = stop


def frame_weights(fr: Frame, radiance: np.ndarray, bracket: Sequence[float], sensor: Sensor):
    """(P,) inverse noise variance (frame units^-2) of pixels of radiance (P, C) merged from the
    bracket (s) (`capture.hdr.bracket_information`, the weights `rig reconstruct` uses)."""
    k = sensor.rate_per_radiance
    rate = np.clip(np.asarray(radiance, float).mean(axis=1), 0.0, None) * k
    return bracket_information(rate, bracket, sensor.noise) * k * k


DESIGN_BASIS = ("halfdiff_td", {**WIDE_THETA_D_BASIS[1], "n_theta_h": 12, "n_phi_d": 1,
                                 "n_theta_d": 8, "theta_d_min_deg": 0.0})  # fmt: skip
"""The basis of the coverage verdict and the design criterion: `WIDE_THETA_D_BASIS` (8 hats in
theta_d, 12.9 deg apart) at 12 theta_h hats and no phi_d term (J = 97, cheap to invert)."""


def design_basis():
    """`DESIGN_BASIS`: hats in theta_d, so that theta_d a plan does not observe shows up as
    unobserved coefficients."""
    name, params = DESIGN_BASIS
    return make_basis(name, **params)


def information(
    planned: Sequence[PlannedFrame], basis, sensor: Sensor, cache: RowCache, albedo: float = 0.3
) -> np.ndarray:
    """(J, J) Fisher information A^T W A of the plan (channel 0), W the sensor's inverse noise
    variance (`frame_weights`) at the radiance of a grey Lambertian of ``albedo`` (column 0 of
    A is the radiance of a white one)."""
    J = int(basis.n_functions)
    G = np.zeros((J, J))
    if hasattr(cache, "prefetch"):
        cache.prefetch(basis, frames_of(planned))
    for p in planned:
        fr = p.frame
        A = cache(
            basis,
            fr.normals,
            fr.views,
            fr.lighting,
            dtype=np.float64,
            **({"points": fr.points} if fr.points is not None else {}),
        )[0]
        w = frame_weights(fr, albedo * A[:, :1], p.exposures_s, sensor)
        G += (A * w[:, None]).T @ A
    return G


def coefficient_variance(G: np.ndarray, prior_variance: float = 1.0) -> np.ndarray:
    """(J,) posterior variance of each coefficient relative to its prior, for information G
    (J, J) and a Gaussian prior of ``prior_variance`` per coefficient (1/sr^2):
    diag((G + I / prior)^-1) / prior, in (0, 1]; ~1 = the plan does not observe it."""
    J = G.shape[0]
    post = np.linalg.inv(G + np.eye(J) / prior_variance)
    return np.clip(np.diag(post) / prior_variance, 0.0, 1.0)


# -- the prediction -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prediction:
    """Predicted novel-lighting error per reference material and environment: ``errors``
    {material: {environment: relative RMSE}}; ``basis`` the fit's basis name and params."""

    errors: dict
    basis: dict

    def worst(self) -> tuple[str, str, float]:
        m, e = max(
            ((m, e) for m in self.errors for e in self.errors[m]),
            key=lambda k: self.errors[k[0]][k[1]],
        )
        return m, e, float(self.errors[m][e])

    def mean(self) -> float:
        return float(np.mean([v for d in self.errors.values() for v in d.values()]))


FOLDS = 4
"""Cross-validation folds of the ridge lambda rule (those of `fit_frames`' ``lam='auto'``)."""
SOLVERS = ("sparsa", "frames", "auto", "ridge")
PREDICTION_TOL = 1e-4
"""Relative duality gap the ``sparsa`` prediction's fits are solved to (`Evaluator.gram_fit`)."""
PREDICTION_MAX_ITER = 20000
"""SpaRSA's iteration cap of the x >= 0 fits of the ``sparsa`` prediction (they certify the
gap in 100-200)."""
PREDICTION_LAMBDA = "3e-6max"
"""lambda of the ``sparsa`` prediction: the fraction of lambda_max the held-out rule of
`fit_frames` picks on the default plan (3e-6); the novel error of its fits moves by < 0.2
points between 1e-5 and 1e-6 (docs/benchmarks.md, issue 13), so the rule's 132 held-out solves
per material are skipped."""


def channel_gram(A: np.ndarray, w: np.ndarray, shared: bool | None = None) -> np.ndarray:
    """A^T W A (C, J, J) of rows A (C, P, J) and weights w (P,): one product for channels with
    the same rows (``shared``; None: compared), dense (800 x 385 rows: as fast as a sparse
    product, without its conversions)."""
    if shared is None:
        shared = all(np.array_equal(A[0], A[c]) for c in range(1, A.shape[0]))
    G0 = (A[0] * w[:, None]).T @ A[0]
    return np.stack(
        [G0 if shared or c == 0 else (A[c] * w[:, None]).T @ A[c] for c in range(A.shape[0])]
    )


def _basis_key(basis) -> tuple:
    return (basis.name, tuple(sorted(basis.params.items())))


def channel_normal_equations(A: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple:
    """Weighted normal equations of one frame: rows A (C, P, J), pixels b (P, C), weights w
    (P,) -> (A^T W A (C, J, J), A^T W b (C, J), b^T W b (C,)); channels with the same rows share
    one product, and sparse rows (a point light touches a few hats) are multiplied as sparse."""

    def gram(a):
        if np.count_nonzero(a) < 0.2 * a.size:
            s = sparse.csr_matrix(a)
            return np.asarray((s.T @ sparse.diags(w) @ s).todense())
        return (a * w[:, None]).T @ a

    G0 = gram(A[0])
    same = all(np.array_equal(A[0], A[c]) for c in range(1, A.shape[0]))
    G = np.stack([G0 if same or c == 0 else gram(A[c]) for c in range(A.shape[0])])
    g = np.einsum("cpj,p,pc->cj", A, w, b)
    return G, g, np.einsum("p,pc->c", w, b * b)


def ridge_solve(G: np.ndarray, g: np.ndarray, mu: float) -> np.ndarray:
    """argmin x^T G x / 2 - g^T x + mu |x|^2 / 2 for one channel: (G + mu I)^-1 g."""
    return np.linalg.solve(G + mu * np.eye(G.shape[0]), g)


def ridge_path(G: np.ndarray, g: np.ndarray, mus: Sequence[float]) -> np.ndarray:
    """(len(mus), J) `ridge_solve` for every mu, from one eigendecomposition of G (J, J)."""
    lam, V = np.linalg.eigh(G)
    proj = V.T @ g
    return (proj[None, :] / (np.clip(lam, 0.0, None)[None, :] + np.asarray(mus)[:, None])) @ V.T


def ridge_fit(
    parts: Sequence[tuple], labels: Sequence[int], samples: np.ndarray, grid: Sequence[float]
) -> np.ndarray:
    """Coefficients (C, J) of the ridge fit with the multi-frame lambda rule: K-fold held-out
    error (folds of whole frames when there are >= K, else of pixels: `fold_rule`) over ``grid``
    fractions of the mean diagonal of A^T W A, one fraction for all channels (chosen on the
    channel-mean system: one eigendecomposition per fold), then the same
    non-negativity refit as `fit_frames` (`reconstruct.nonnegative`, ``samples`` its basis
    samples). ``parts``: per frame and fold, (G, g, btb) from `channel_normal_equations`;
    ``labels`` their fold indices."""
    folds = sorted(set(labels))
    per_fold = {
        k: [sum(p[i] for p, lab in zip(parts, labels, strict=True) if lab == k) for i in range(3)]
        for k in folds
    }
    G, g, btb = (sum(per_fold[k][i] for k in folds) for i in range(3))
    C, J = g.shape
    scale = np.trace(G, axis1=1, axis2=2) / J
    cv = np.zeros(len(grid))
    for k in folds:  # held-out error of the channel-mean system (one fraction for all channels)
        Gk, gk, bk = (np.mean(a, axis=0) for a in per_fold[k])
        xs = ridge_path(G.mean(0) - Gk, g.mean(0) - gk, np.asarray(grid) * scale.mean())
        err = np.einsum("ij,jk,ik->i", xs, Gk, xs) - 2.0 * xs @ gk + bk
        cv += np.clip(err, 0.0, None) / (bk or 1.0)
    frac = grid[int(np.argmin(cv))]
    X = np.zeros((C, J))
    for c in range(C):
        mu = frac * scale[c]
        gram = Gram(G[c], g[c], float(btb[c]), 1)
        X[c] = ridge_solve(G[c], g[c], mu)
        X[c], _ = nonnegative_refit(
            gram, X[c], samples, lambda gr, x0, mu=mu: ridge_solve(gr.ata, gr.atb, mu)
        )
    return X


@dataclass
class Evaluator:
    """The prediction's fixed parts: the sphere pixels it is judged on and the true renders
    there under every novel environment, the row cache and the sensor (reused for every plan
    and candidate it evaluates). ``solver``: ``sparsa`` (default: the real fit's lasso, basis
    rule, noise weights and non-negativity at `PREDICTION_LAMBDA`, in Gram form and
    converged: `gram_fit`), ``frames`` (`fit_frames` itself at `PREDICTION_LAMBDA`: stacked
    rows, SpaRSA capped at ``max_iter``; the same optimum, but it stops at gaps of 0.3-0.9),
    ``auto`` (the same with the held-out lambda rule, ``lam='auto'``: ~40x slower) or ``ridge``
    (the same system, weights, held-out rule and refit with an L2 prior: milliseconds, but it
    over-predicts sharp lobes 2-3x)."""

    novel: Mapping[str, Environment]
    materials: Sequence[str] = tuple(REFERENCE_MATERIALS)
    sensor: Sensor = field(default_factory=Sensor)
    eval_size: int = 32
    eval_pixels: int | None = None
    noise: bool = True
    seed: int = 0
    solver: str = "sparsa"
    max_iter: int = 5000
    pixels_fitted: int | None = None
    cache: RowCache = field(default_factory=RowCache)

    def __post_init__(self):
        unknown = [m for m in self.materials if m not in REFERENCE_MATERIALS]
        if unknown:
            raise ConfigError(
                f"plan check: unknown reference material(s) {unknown}; valid: "
                + ", ".join(REFERENCE_MATERIALS)
            )
        if self.solver not in SOLVERS:
            raise ConfigError(
                f"plan check: solver {self.solver!r} is unknown; valid: " + ", ".join(SOLVERS)
            )
        self.brdfs = {
            m: make_brdf(REFERENCE_MATERIALS[m][0], **REFERENCE_MATERIALS[m][1])
            for m in self.materials
        }
        # every pixel of an eval_size sphere (32: 812): a random few hundred of a finer one made
        # the error of the fine theta_d basis swing 2x with the sample (its rim pixels dominate)
        self.eval_normals = sphere_pixels(self.eval_size, self.eval_pixels, self.seed + 1)
        self.truth = {
            (m, e): render(b, self.eval_normals, env)
            for m, b in self.brdfs.items()
            for e, env in self.novel.items()
        }
        self._renders: dict[tuple, np.ndarray] = {}
        self._samples: dict[tuple, np.ndarray] = {}
        self._warm: dict[tuple, tuple] = {}
        self.iterations = 0  # ADMM iterations of every `gram_fit` (diagnostic)
        self._grams: dict[tuple, tuple] = {}
        self._weights: dict[tuple, tuple] = {}
        self._shared: dict[int, tuple] = {}
        self._stacked: dict[tuple, tuple] = {}
        self._plans: dict[tuple, list] = {}  # frame ids -> the frames (`blocks`)
        self.gaps: dict[str, np.ndarray] = {}

    def observed(self, m: str, p: PlannedFrame) -> np.ndarray:
        key = (m, id(p.frame))
        if key not in self._renders:  # the value holds the frame, so its id stays its own
            fr = p.frame
            same = (m, frame_signature(fr))  # the turned sphere's frames render alike
            if same not in self._renders:
                self._renders[same] = (
                    fr,
                    render(self.brdfs[m], fr.normals, fr.lighting, fr.views, points=fr.points),
                )
            self._renders[key] = (fr, self._renders[same][1])
        return self._renders[key][1]

    def frames(self, m: str, planned: Sequence[PlannedFrame], draw: int = 0) -> list[Frame]:
        """The frames of material ``m``: rendered, with the sensor's noise (seeded per frame
        name) and its inverse-variance weights (normalised to a mean of 1 over the frames).
        With ``pixels_fitted`` (the pixels a frame the real fit uses, e.g. 2000 for `rig
        reconstruct --session`), the noise of a frame's P sampled pixels is scaled by
        sqrt(P / pixels_fitted): they carry the information of the pixels the fit will see.
        ``draw`` > 0: another noise draw (its own seed)."""
        out = []
        for p in planned:
            b, w = self.noisy(m, p, draw)
            out.append(replace(p.frame, pixels=b, weight=w))
        mean = float(np.mean(np.concatenate([np.atleast_1d(f.weight) for f in out])))
        return [replace(f, weight=f.weight / mean) for f in out]

    def noisy(self, m: str, p: PlannedFrame, draw: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(pixels (P, C), raw weights (P,)) of frame ``p`` of material ``m`` (see `frames`)."""
        b = self.observed(m, p)
        key = (m, id(p.frame))
        if key not in self._weights:  # the value holds the frame, so its id stays its own
            w = frame_weights(p.frame, b, p.exposures_s, self.sensor)
            if self.pixels_fitted:
                w = w * (self.pixels_fitted / p.frame.n_pixels)
            self._weights[key] = (p.frame, w)
        w = self._weights[key][1]
        if self.noise:
            extra = [256 + draw] if draw else []  # name bytes are < 256: no clash
            rng = np.random.default_rng([self.seed, *p.frame.name.encode(), *extra])
            b = b + rng.normal(size=b.shape) / np.sqrt(w)[:, None]
        return b, w

    def rows(self, basis, fr: Frame) -> np.ndarray:
        kw = {"points": fr.points} if fr.points is not None else {}
        return self.cache(basis, fr.normals, fr.views, fr.lighting, dtype=np.float64, **kw)

    def fit(self, m: str, planned: Sequence[PlannedFrame], basis, draw: int = 0) -> np.ndarray:
        """Coefficients (C, J) of material ``m`` fitted on the plan's frames (noise ``draw``) by
        the solver."""
        if self.solver == "sparsa":
            return self.gram_fit(m, planned, basis, draw)
        frames = self.frames(m, planned, draw)
        if self.solver != "ridge":
            lam = PREDICTION_LAMBDA if self.solver == "frames" else "auto"
            return fit_frames(
                frames, basis, lam=lam, tol=1e-4, max_iter=self.max_iter, assemble=self.cache
            ).coefficients
        by = fold_rule(len(frames), FOLDS)
        parts, labels = [], []
        for i, fr in enumerate(frames):
            A = self.rows(basis, fr)
            if by == "frame":
                parts.append(channel_normal_equations(A, fr.pixels, fr.weight))
                labels.append(i % FOLDS)
                continue
            lab = np.arange(fr.n_pixels) % FOLDS
            for k in range(FOLDS):
                s = lab == k
                parts.append(channel_normal_equations(A[:, s], fr.pixels[s], fr.weight[s]))
                labels.append(k)
        return ridge_fit(parts, labels, self.samples(basis), DEFAULT_LAMBDA_GRID)

    def normal_equations(self, m: str, p: PlannedFrame, basis, draw: int = 0) -> tuple:
        """(A^T W A (C, J, J), A^T W b (C, J), b^T W b (C,), sum of W) of frame ``p`` of material
        ``m`` (noise ``draw``) with its raw weights (`frames` before the normalisation)."""
        return self.block_normal_equations(m, (p,), basis, draw)

    def block_normal_equations(
        self, m: str, block: Sequence[PlannedFrame], basis, draw: int = 0
    ) -> tuple:
        """`normal_equations` summed over the frames of ``block``; A^T W A is cached per
        material, basis and block (the plan, a candidate: draws and candidates share them).
        Frames with the same rows (`RowCache.prefetch`) are summed as one: A^T (W1 + W2) A."""
        key = (m, _basis_key(basis), tuple(id(p.frame) for p in block))
        fresh = key not in self._grams
        groups: dict[int, list] = {}  # id(A) -> [A, summed weights, summed W b]
        btb, total = 0.0, 0.0
        for p in block:
            b, w = self.noisy(m, p, draw)
            A = self.rows(basis, p.frame)
            wb = w[:, None] * b
            group = groups.setdefault(id(A), [A, 0.0, 0.0])
            group[1], group[2] = group[1] + w, group[2] + wb
            btb = btb + np.sum(wb * b, axis=0)
            total += float(w.sum())
        g, G = 0.0, 0.0
        shared = [grp for grp in groups.values() if self.shared_rows(grp[0])]
        if shared:  # LED frames: their channel-0 rows stacked, sparse (cached), one product
            S, St = self.stacked([grp[0] for grp in shared])
            wb = np.concatenate([grp[2] for grp in shared])
            g = g + (St @ wb).T
            if fresh:
                w = np.concatenate([grp[1] for grp in shared])
                G0 = (St @ S.multiply(w[:, None]).tocsr()).toarray()
                G = G + np.repeat(G0[None], wb.shape[1], axis=0)
        for A, w, wb in (grp for grp in groups.values() if not self.shared_rows(grp[0])):
            g = g + np.stack([wb[:, c] @ A[c] for c in range(A.shape[0])])
            if fresh:
                G = G + channel_gram(A, w, False)
        if fresh:  # the value holds the frames, so their ids stay theirs
            self._grams[key] = ([p.frame for p in block], G)
        return self._grams[key][1], g, btb, total

    def stacked(self, rows: Sequence[np.ndarray]) -> tuple:
        """The channel-0 rows of ``rows`` (each (C, P, J)) one under another, as a sparse
        (sum P, J) matrix and its transpose (CSR), cached: an LED frame's row has a few
        non-zero functions (6 of 385, 11 of 193), so A^T W A costs 10-30 ms instead of a
        dense product's 90-240 ms (19,200 x 385 rows)."""
        key = tuple(id(A) for A in rows)
        if key not in self._stacked:  # the value holds the arrays, so their ids stay theirs
            S = sparse.csr_matrix(np.concatenate([A[0] for A in rows]))
            self._stacked[key] = (list(rows), (S, S.T.tocsr()))
        return self._stacked[key][1]

    def shared_rows(self, A: np.ndarray) -> bool:
        """Whether every channel of rows A (C, P, J) has the same rows (LED frames), cached."""
        if id(A) not in self._shared:  # the value holds A, so its id stays its own
            same = all(np.array_equal(A[0], A[c]) for c in range(1, A.shape[0]))
            self._shared[id(A)] = (A, same)
        return self._shared[id(A)][1]

    def blocks(self, planned: Sequence[PlannedFrame]) -> list[Sequence[PlannedFrame]]:
        """``planned`` as blocks of frames whose normal equations are cached apart: a plan
        predicted before (`predict` registers each) and what follows it (a candidate)."""
        ids = tuple(id(p.frame) for p in planned)
        for known in sorted(self._plans, key=len, reverse=True):
            if len(known) < len(ids) and ids[: len(known)] == known:
                return [planned[: len(known)], planned[len(known) :]]
        return [planned]

    def gram_fit(self, m: str, planned: Sequence[PlannedFrame], basis, draw: int = 0):
        """Coefficients (C, J): `fit_frames`' lasso at `PREDICTION_LAMBDA` with its penalty
        weights and its non-negativity, on the normal equations of the frames (noise
        ``draw``) summed from the cached rows (`normal_equations`, with the weights normalised
        to a mean of 1 as `frames` does) and solved to a relative duality gap of
        `PREDICTION_TOL`, warm-started at the last fit of ``m`` on this basis (the plan before
        a candidate, the draw before). Non-negativity as `fit_frames` has it: a basis of
        non-negative functions (``basis.nonnegative``, e.g. `WIDE_THETA_D_BASIS`) is fitted with
        x >= 0 (`reconstruct.sparsa.sparsa`, its one-sided gap: 100-200 iterations); a signed
        one by `reconstruct.gram_lasso.lasso_gram` and the penalty refit. The gaps reached are
        kept in ``gaps`` (material -> (C,), the last solve of each channel)."""
        parts = [self.block_normal_equations(m, b, basis, draw) for b in self.blocks(planned)]
        n_rows = sum(p.frame.n_pixels for p in planned)
        mean = sum(q[3] for q in parts) / n_rows
        G, g, btb = (sum(q[i] for q in parts) / mean for i in range(3))
        frac = parse_lambda(PREDICTION_LAMBDA)[1]
        weights = _penalty(basis)
        key = (m, basis.name, tuple(sorted(basis.params.items())))
        warm = self._warm.setdefault(key, ({}, {}, {}))  # per channel: x and the ADMM dual
        X, gaps = np.zeros(g.shape), np.zeros(g.shape[0])
        exact = bool(getattr(basis, "nonnegative", False))
        for c in range(g.shape[0]):
            gram = Gram(G[c], g[c], float(btb[c]), n_rows)
            if exact:  # x >= 0, as `fit_frames` fits a basis of non-negative functions
                r = sparsa(gram=gram, lambda_fraction=frac, weights=weights, tol=PREDICTION_TOL,
                           max_iter=PREDICTION_MAX_ITER, x0=warm[c].get("x"), nonnegative=True)  # fmt: skip
                self.iterations += r.iterations
                X[c] = warm[c]["x"] = r.x
                gaps[c] = r.final_gap
                continue
            last = {}

            def solve(gr, x0, last=last, state=warm[c]):
                last["r"] = lasso_gram(gr, weights, frac, x0, tol=PREDICTION_TOL, state=state)
                self.iterations += state["iterations"]
                return last["r"].x

            x = solve(gram, warm[c].get("x"))
            X[c], _ = nonnegative_refit(gram, x, self.samples(basis), solve)
            warm[c]["x"] = X[c]
            gaps[c] = last["r"].final_gap
        self.gaps[m] = gaps
        return X

    def samples(self, basis) -> np.ndarray:
        """`reconstruct.nonnegative.basis_samples` of ``basis``, computed once per basis."""
        key = (basis.name, tuple(sorted(basis.params.items())))
        if key not in self._samples:
            self._samples[key] = basis_samples(basis)
        return self._samples[key]

    def predict(
        self,
        planned: Sequence[PlannedFrame],
        basis: Any = "auto",
        materials: Sequence[str] | None = None,
        draws: int = 1,
    ) -> Prediction:
        """Fit every reference material (or ``materials``) on the plan's frames and render it
        under the novel environments (see the module doc); with ``draws`` > 1 (and noise), the
        error is the mean over that many noise draws (one draw moved a suggestion's predicted
        error 2x: docs/benchmarks.md, issue 13)."""
        if draws < 1:
            raise ConfigError(f"plan check: draws={draws} must be >= 1 (noise draws to average)")
        chosen = frames_basis(frames_of(planned)) if basis == "auto" else basis
        self._plans.setdefault(tuple(id(p.frame) for p in planned), list(planned))
        with threadpool_limits(limits=1, user_api="blas"):  # see `check_plan_frames`
            self.cache.prefetch(chosen, frames_of(planned))
            return self._predict(planned, chosen, materials, draws)

    def _predict(self, planned, chosen, materials, draws) -> Prediction:
        errors: dict = {}
        for m in materials or self.materials:
            errors[m] = dict.fromkeys(self.novel, 0.0)
            n = draws if self.noise else 1
            for draw in range(n):
                X = self.fit(m, planned, chosen, draw)
                for e, env in self.novel.items():
                    A = self.cache(chosen, self.eval_normals, None, env, dtype=np.float64)
                    pred = np.matmul(A, X[:, :, None])[..., 0].T
                    truth = self.truth[(m, e)]
                    err = float(np.linalg.norm(pred - truth) / np.linalg.norm(truth))
                    errors[m][e] += err / n
        return Prediction(errors, {"name": chosen.name, **chosen.params})


# -- suggestions ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Candidate:
    """A frame the plan could add: ``kind`` "led", "angle" or "environment", a description
    (e.g. "LED at elevation -30 deg, azimuth 150 deg"), and its planned frames."""

    kind: str
    label: str
    frames: tuple[PlannedFrame, ...]
    position_m: tuple[float, float, float] | None = None
    angle_deg: float | None = None


def dome_candidates(
    radius_m: float,
    existing: np.ndarray,
    elevations_deg=(-30.0, 0.0, 30.0, 60.0),
    azimuths_deg=tuple(range(0, 360, 30)),
) -> list[np.ndarray]:
    """Candidate LED positions (3,) m on a dome of ``radius_m``, at the given elevations x
    azimuths (from +Z toward +X), except those within 5 deg of an existing LED."""
    ex = np.asarray(existing, float).reshape(-1, 3)
    exd = ex / np.linalg.norm(ex, axis=1, keepdims=True) if len(ex) else ex
    out = []
    for el in elevations_deg:
        for az in azimuths_deg:
            e, a = math.radians(el), math.radians(az)
            d = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
            if len(exd) and float(np.max(exd @ d)) > math.cos(math.radians(5.0)):
                continue
            out.append(radius_m * d)
    return out


def led_candidate(
    position: np.ndarray,
    bracket: Sequence[float],
    normals: np.ndarray,
    led_irradiance: float,
    object_radius_m: float,
) -> Candidate:
    p = np.asarray(position, float)
    r = float(np.linalg.norm(p))
    el = math.degrees(math.asin(p[1] / r))
    az = math.degrees(math.atan2(p[0], p[2])) % 360.0
    irr = np.full((1, 3), led_irradiance / r**2)
    fr = Frame(
        np.zeros((len(normals), 3)),
        normals,
        NearLights(p[None], irr, np.zeros(3)),
        name=f"extra-el{el:g}-az{az:g}",
        kind="leds",
        points=object_radius_m * normals,
    )
    return Candidate(
        "led",
        f"add an LED at elevation {el:.0f} deg, azimuth {az:.0f} deg ({r:.2f} m): one frame",
        (PlannedFrame(fr, tuple(bracket), 0.0),),
        position_m=tuple(float(c) for c in p),
    )


def arc_candidate(
    elevation_deg: float,
    azimuths_deg: Sequence[float],
    radius_m: float,
    bracket: Sequence[float],
    normals: np.ndarray,
    led_irradiance: float,
    object_radius_m: float,
) -> Candidate:
    """Candidate: an arc of LEDs at one elevation (one frame each), e.g. behind the object."""
    frames = []
    for az in azimuths_deg:
        e, a = math.radians(elevation_deg), math.radians(az)
        p = radius_m * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
        frames += led_candidate(p, bracket, normals, led_irradiance, object_radius_m).frames
    az = f"{min(azimuths_deg):g}-{max(azimuths_deg):g}"
    return Candidate(
        "leds",
        f"add {len(frames)} LEDs at elevation {elevation_deg:g} deg, "
        f"azimuths {az} deg ({radius_m:.2f} m): one frame each",
        tuple(frames),
    )


@dataclass(frozen=True)
class Suggestion:
    """A greedy pick: the candidate, the design criterion after adding it (relative to the
    plan's), and the predicted errors of the plan with every pick so far."""

    candidate: Candidate
    criterion_ratio: float
    prediction: Prediction | None = None


def novel_render_rows(evaluator: Evaluator, basis) -> np.ndarray:
    """(N, J) channel-0 rows of the novel renders (every environment's evaluation pixels)."""
    return np.concatenate(
        [
            evaluator.cache(basis, evaluator.eval_normals, None, env, dtype=np.float64)[0]
            for env in evaluator.novel.values()
        ]
    )


def design_criterion(G: np.ndarray, R: np.ndarray, prior_variance: float = 1.0) -> float:
    """Predicted variance of the novel renders R (N, J) x: trace(R (G + I/prior)^-1 R^T) / N."""
    return moment_criterion(G, R.T @ R, R.shape[0], prior_variance)


def moment_criterion(G: np.ndarray, S: np.ndarray, n: int, prior_variance: float = 1.0) -> float:
    """`design_criterion` from the moments S = R^T R (J, J) of its n rows:
    trace((G + I/prior)^-1 S) / n (J right-hand sides instead of N)."""
    factor = cho_factor(G + np.eye(G.shape[0]) / prior_variance)
    return float(np.trace(cho_solve(factor, S)) / n)


SUGGESTION_DRAWS = 4
"""Noise draws the predicted error of a suggestion is averaged over (`suggest`)."""


def screen_candidates(
    planned: Sequence[PlannedFrame], candidates: Sequence[Candidate], evaluator: Evaluator
) -> tuple[list[float], float, np.ndarray]:
    """The screen of `suggest`: (`design_criterion` of the plan with each candidate, of the
    plan alone, the plan's information on `design_basis` (J, J))."""
    basis = design_basis()
    R = novel_render_rows(evaluator, basis)
    R = R / np.sqrt(np.mean(R**2))
    evaluator.cache.prefetch(basis, [p.frame for c in candidates for p in c.frames])
    S, n = R.T @ R, R.shape[0]
    G = information(planned, basis, evaluator.sensor, evaluator.cache)
    scores = [
        moment_criterion(G + information(c.frames, basis, evaluator.sensor, evaluator.cache), S, n)
        for c in candidates
    ]
    return scores, moment_criterion(G, S, n), G


SUGGESTION_SCREEN = 2
"""Candidates `suggest` predicts (the best by the design criterion)."""


def assemble_screened(
    planned: Sequence[PlannedFrame],
    candidates: Sequence[Candidate],
    evaluator: Evaluator,
    scores: Sequence[float],
    screen: int = SUGGESTION_SCREEN,
) -> None:
    """Assemble (cache) the material-independent rows the prediction of the ``screen`` best
    candidates by ``scores`` will use: the plan's and the candidate's frames and the novel
    renders, on the basis of the plan with the candidate (what `check_plan_frames` runs
    beside the plan's own prediction)."""
    for k in np.argsort(scores)[: max(screen, 1)]:
        frames = frames_of([*planned, *candidates[int(k)].frames])
        chosen = frames_basis(frames)
        evaluator.cache.prefetch(chosen, frames)
        for fr in frames:
            evaluator.rows(chosen, fr)
        for env in evaluator.novel.values():
            evaluator.cache(chosen, evaluator.eval_normals, None, env, dtype=np.float64)


def suggest(
    planned: Sequence[PlannedFrame],
    candidates: Sequence[Candidate],
    evaluator: Evaluator,
    *,
    top: int = 3,
    screen: int = SUGGESTION_SCREEN,
    materials: Sequence[str] | None = None,
    draws: int = SUGGESTION_DRAWS,
    screened: tuple | None = None,
) -> list[Suggestion]:
    """One greedy experimental-design step. The candidates are screened by `design_criterion`
    after adding each to the plan (the predicted variance of the novel renders on
    `design_basis`, with the sensor noise model: cheap); the ``screen`` best are then predicted
    (`Evaluator.predict` of the plan with the candidate, for ``materials``, default all) and
    the ``top`` of those with the lowest mean predicted error (over ``draws`` noise draws) are
    returned, best first. ``screened``: `screen_candidates` of these arguments, if done."""
    scores, base, _ = screened or screen_candidates(planned, candidates, evaluator)
    out = []
    for k in np.argsort(scores)[: max(screen, 1)]:
        c = candidates[int(k)]
        pred = evaluator.predict([*planned, *c.frames], materials=materials, draws=draws)
        out.append(Suggestion(c, scores[int(k)] / base if base > 0 else 1.0, pred))
    out.sort(key=lambda s: s.prediction.mean())
    return out[:top]


# -- the whole check ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanCheck:
    """Everything `rig plan check` reports (see the module doc); ``warnings`` says in words
    what the plan will miss (empty: predicted fine)."""

    plan: str
    n_frames: int
    n_pixels: int
    coverage: Coverage
    basis: dict
    variance: np.ndarray
    design_variance: np.ndarray
    prediction: Prediction
    suggestions: tuple[Suggestion, ...]
    warnings: tuple[str, ...]
    timings_s: dict

    @property
    def predicted_miss(self) -> bool:
        return self.prediction.worst()[2] > MISS_ERROR

    def unobserved(self, variance: np.ndarray | None = None) -> np.ndarray:
        v = self.design_variance if variance is None else variance
        return np.flatnonzero(v > UNOBSERVED_VARIANCE)

    def weak(self, variance: np.ndarray | None = None) -> np.ndarray:
        v = self.design_variance if variance is None else variance
        return np.flatnonzero((v > WEAK_VARIANCE) & (v <= UNOBSERVED_VARIANCE))

    def to_dict(self) -> dict:
        """JSON-able digest (what ``rig plan check --json`` prints)."""
        cov = self.coverage
        return {
            "plan": self.plan,
            "frames": self.n_frames,
            "pixels_per_frame": self.n_pixels,
            "coverage": {
                "theta_d_max_deg": cov.theta_d_max_deg,
                "fraction_theta_d_above_45": cov.fraction_above(45.0),
                "pairs": cov.pairs,
                "theta_h_theta_d": cov.theta_h_theta_d().tolist(),
                "edges_deg": [e.tolist() for e in cov.edges_deg],
            },
            "fit_basis": self.basis,
            "coefficients": {
                "fit_basis": {
                    "n": int(self.variance.size),
                    "unobserved": self.unobserved(self.variance).tolist(),
                    "weak": self.weak(self.variance).tolist(),
                },
                "design_basis": {
                    "name": design_basis().name,
                    **design_basis().params,
                    "n": int(self.design_variance.size),
                    "unobserved": self.unobserved().tolist(),
                    "weak": self.weak().tolist(),
                },
            },
            "predicted_novel_error": self.prediction.errors,
            "predicted_miss": self.predicted_miss,
            "suggestions": [
                {
                    "kind": s.candidate.kind,
                    "label": s.candidate.label,
                    "position_m": s.candidate.position_m,
                    "angle_deg": s.candidate.angle_deg,
                    "criterion_ratio": s.criterion_ratio,
                    "predicted_novel_error": s.prediction.errors if s.prediction else None,
                }
                for s in self.suggestions
            ],
            "warnings": list(self.warnings),
            "timings_s": self.timings_s,
        }

    def summary(self) -> str:
        """Human-readable report (what ``rig plan check`` prints)."""
        cov = self.coverage
        lines = [
            f"plan {self.plan!r}: {self.n_frames} frames a fit uses "
            f"({self.n_pixels} sampled pixels each)",
            f"  coverage: theta_d observed up to {cov.theta_d_max_deg:.0f} deg; "
            f"{cov.fraction_above(45.0):.1%} of the observed light at theta_d > 45 deg",
            f"  fit basis: {self.basis['name']} ({self.variance.size} functions per colour "
            f"channel{_shape(self.basis)}: {self.unobserved(self.variance).size} unobserved, "
            f"{self.weak(self.variance).size} weak)",
            f"  theta_d hats ({self.design_variance.size} functions per colour channel): "
            f"{self.unobserved().size} unobserved, {self.weak().size} weak",
            "  predicted novel-lighting error (relative RMSE, unscaled):",
        ]
        envs = list(next(iter(self.prediction.errors.values())))
        lines.append("    " + f"{'material':16s}" + "".join(f"{e:>10s}" for e in envs))
        for m, errs in self.prediction.errors.items():
            lines.append("    " + f"{m:16s}" + "".join(f"{errs[e]:10.1%}" for e in envs))
        for s in self.suggestions:
            text = f"  suggestion: {s.candidate.label} (novel-render variance x{s.criterion_ratio:.2f})"
            if s.prediction is not None:
                text += "; predicted " + ", ".join(
                    f"{m} under {e} {self.prediction.errors[m][e]:.1%} -> {v:.1%}"
                    for m, errs in s.prediction.errors.items()
                    for e, v in errs.items()
                )
            lines.append(text)
        lines += [f"  WARNING: {w}" for w in self.warnings] or ["  predicted: ok"]
        return "\n".join(lines)


def _shape(basis: dict) -> str:
    """``, 24 theta_h x 8 theta_d x 1 phi_d``: a halfdiff-like basis' grid (as `rig report`
    words it), or nothing."""
    dims = [(k, w) for k, w in (("n_theta_h", "theta_h"), ("n_theta_d", "theta_d"),
                                ("n_phi_d", "phi_d")) if k in basis]  # fmt: skip
    return (", " + " x ".join(f"{basis[k]} {w}" for k, w in dims)) if dims else ""


def check_plan_frames(
    planned: Sequence[PlannedFrame],
    evaluator: Evaluator,
    candidates: Sequence[Candidate] = (),
    *,
    plan_name: str = "plan",
    basis: Any = "auto",
    suggestions: int = 3,
) -> PlanCheck:
    """The whole check of a plan's frames (`plan_frames`): coverage, coefficient variances of the
    fit basis and of `design_basis`, the prediction and the greedy suggestions.

    BLAS runs on one thread: the check's products and factorisations are J x J (J <= 385), and
    OpenBLAS's threads on a busy 2-core machine made them 10-70x slower (`numpy.linalg.eigh`
    of 193 x 193: 0.79 s on 2 threads, 0.012 s on one, load ~9; docs/benchmarks.md, issue 22).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _check_plan_frames(
            planned, evaluator, candidates, plan_name=plan_name, basis=basis,
            suggestions=suggestions,
        )  # fmt: skip


def _check_plan_frames(planned, evaluator, candidates, *, plan_name, basis, suggestions):

    t0 = time.perf_counter()
    frames = frames_of(planned)
    chosen = frames_basis(frames) if basis == "auto" else basis
    dbasis = design_basis()
    # the suggestions' screen (design basis rows and information) and the coverage run beside
    # the prediction (their own cache entries; compiled kernels and BLAS release the GIL)
    with ThreadPoolExecutor(2) as pool:
        screening = (
            pool.submit(screen_candidates, planned, candidates, evaluator) if candidates else None
        )
        covering = pool.submit(coverage, frames)
        warming = (
            pool.submit(
                lambda: assemble_screened(planned, candidates, evaluator, screening.result()[0])
            )
            if screening
            else None
        )
        t1 = time.perf_counter()
        pred = evaluator.predict(planned, chosen)  # assembles (and caches) the fit basis' rows
        t2 = time.perf_counter()
        var = coefficient_variance(information(planned, chosen, evaluator.sensor, evaluator.cache))
        screened = screening.result() if screening else None
        cov = covering.result()
        if warming:
            warming.result()
    G_design = (
        screened[2] if screened else information(planned, dbasis, evaluator.sensor, evaluator.cache)
    )
    dvar = coefficient_variance(G_design)
    t3 = time.perf_counter()
    worst = [m for m in pred.errors if max(pred.errors[m].values()) > MISS_ERROR] or [
        pred.worst()[0]
    ]  # the gain is predicted for the materials the plan misses
    picks = (
        tuple(
            suggest(
                planned, candidates, evaluator, top=suggestions, materials=worst, screened=screened
            )
        )
        if candidates
        else ()
    )
    t4 = time.perf_counter()
    warnings = []
    if cov.theta_d_max_deg < GRAZING_THETA_D_DEG:
        step = 90.0 / (dbasis.n_theta_d - 1)
        v = dvar[1:].reshape(dbasis.n_theta_h, dbasis.n_theta_d, dbasis.n_phi_d)
        beyond = [b for b in range(dbasis.n_theta_d) if b * step > cov.theta_d_max_deg]
        hats = ", ".join(f"{b * step:.0f} (median {np.median(v[:, b]):.2f})" for b in beyond)
        warnings.append(
            f"theta_d gap: the plan observes theta_d only up to {cov.theta_d_max_deg:.0f} deg "
            f"(< {GRAZING_THETA_D_DEG:.0f} deg), so a Fresnel rise toward grazing is not "
            f"measured; the theta_d hats beyond it, at {hats or 'none'} deg (relative posterior "
            "variance), are only extrapolated. Lights behind the object (azimuth > 90 deg from "
            "the camera) reach grazing theta_d"
        )
    m, e, worst_err = pred.worst()
    if worst_err > MISS_ERROR:
        warnings.append(
            f"predicted to miss: {m} under {e} predicted {worst_err:.1%} "
            f"novel-lighting error (> {MISS_ERROR:.0%})"
        )
    return PlanCheck(
        plan_name,
        len(frames),
        int(frames[0].n_pixels),
        cov,
        {"name": chosen.name, **chosen.params},
        var,
        dvar,
        pred,
        picks,
        tuple(warnings),
        {"coverage": t1 - t0, "prediction": t2 - t1, "variance": t3 - t2, "suggestions": t4 - t3},
    )


__all__ = [
    "COVERAGE_BINS",
    "MISS_ERROR",
    "PREDICTION_ENVIRONMENTS",
    "PREDICTION_LAMBDA",
    "PREDICTION_MAX_ITER",
    "PREDICTION_TOL",
    "REFERENCE_MATERIALS",
    "SUGGESTION_DRAWS",
    "SUGGESTION_SCREEN",
    "UNOBSERVED_VARIANCE",
    "WEAK_VARIANCE",
    "Candidate",
    "Coverage",
    "Evaluator",
    "PlanCheck",
    "PlannedFrame",
    "Prediction",
    "RowCache",
    "Sensor",
    "Suggestion",
    "arc_candidate",
    "assemble_screened",
    "channel_gram",
    "check_plan_frames",
    "coefficient_variance",
    "coverage",
    "design_basis",
    "design_criterion",
    "dome_candidates",
    "frame_signature",
    "frame_weights",
    "frames_of",
    "information",
    "led_candidate",
    "moment_criterion",
    "pair_angles",
    "plan_frames",
    "rotation_y",
    "screen_candidates",
    "sphere_pixels",
    "subsample",
    "suggest",
]
