"""The multi-frame fit: mode choice (stacked rows or streamed normal equations), the default
basis by the frames' theta_d reach, lambda by held-out frames, SpaRSA per channel (issue 6).

Pure numpy (Dask only through `reconstruct.distributed`, imported when a client is given).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from reconstruct.bases import DEFAULT_BASIS, make_basis
from reconstruct.distributed import accumulate_dask_folds
from reconstruct.fit import FittedBRDF, keep_nonnegative
from reconstruct.multiframe.frames import Frames, Progress, get_frame
from reconstruct.multiframe.normal_equations import (
    DEFAULT_BATCH_FRAMES,
    DEFAULT_CHUNK_PIXELS,
    FoldedNormalEquations,
    NormalEquations,
    accumulate_folds,
    count_rows,
    fold_rule,
    stack_rows,
)
from reconstruct.sparsa import Gram, parse_lambda, sparsa
from rig.errors import ConfigError, InputError

MODES = ("auto", "stacked", "streamed")


def default_memory_limit() -> int:
    """Bytes the stacked A may take: a quarter of physical memory, at most 2 GiB."""
    try:
        phys = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        phys = 8 << 30
    return int(min(phys // 4, 2 << 30))


def stacked_bytes(n_rows: int, n_functions: int, n_channels: int, dtype: Any) -> int:
    """Estimated bytes of the stacked system: A (C, N, J) in dtype plus b (C, N), with the
    solver's working copies (one scaled copy of A)."""
    item = np.dtype(dtype).itemsize
    return int(2 * n_channels * n_rows * n_functions * item + n_channels * n_rows * 8)


@dataclass(frozen=True)
class ModeChoice:
    """Which accumulation mode runs and why (shown in diagnostics and the CLI summary)."""

    mode: str
    reason: str
    stacked_bytes: int
    memory_limit: int
    n_rows: int
    n_frames: int
    extra: dict = field(default_factory=dict)


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"  # pragma: no cover


def choose_mode(
    n_rows: int,
    n_functions: int,
    n_channels: int,
    *,
    dtype: Any = np.float64,
    mode: str = "auto",
    memory_limit: int | None = None,
    n_frames: int = 0,
) -> ModeChoice:
    """Pick ``stacked`` when the stacked system fits in ``memory_limit`` bytes, else
    ``streamed``; an explicit ``mode`` is honoured (and the reason says so)."""
    if mode not in MODES:
        raise ConfigError(f"multi-frame mode {mode!r} is unknown; valid modes: {', '.join(MODES)}")
    limit = default_memory_limit() if memory_limit is None else int(memory_limit)
    need = stacked_bytes(n_rows, n_functions, n_channels, dtype)
    size = (
        f"stacked A would take {_fmt_bytes(need)} ({n_channels} channels x {n_rows:,} rows x "
        f"{n_functions} functions, {np.dtype(dtype).name})"
    )
    if mode != "auto":
        chosen, reason = mode, f"{mode} requested; {size}"
    elif need <= limit:
        chosen, reason = "stacked", f"{size} <= limit {_fmt_bytes(limit)}"
    else:
        chosen = "streamed"
        reason = (
            f"{size} > limit {_fmt_bytes(limit)}: normal equations of "
            f"{_fmt_bytes(n_channels * (n_functions**2 + n_functions + 1) * 8)} instead"
        )
    return ModeChoice(chosen, reason, need, limit, n_rows, n_frames)


# -- the multi-frame default basis --------------------------------------------------------------

GRAZING_THETA_D_DEG = 60.0
"""Frames "reach grazing theta_d" when some pixel sees light at a difference angle >= this."""
POWER_FRACTION = 0.01
"""Lighting directions carrying less than this fraction of a frame's strongest direction's power
(channel mean of the quadrature weight) do not count as observed."""
WIDE_THETA_D_BASIS = (
    "halfdiff_td",
    {
        "n_theta_h": 16,
        "n_theta_d": 7,
        "n_phi_d": 2,
        "theta_d": "hat",
        "phi_d": "hat",
        "cos_floor": 0.02,
        "theta_d_min_deg": 90.0 / 7,
    },
)
NARROW_THETA_D_BASIS = ("halfdiff", {"n_theta_h": 24, "n_theta_d": 4, "n_phi_d": 2})


def theta_d_reach(frames: Frames) -> float:
    """The largest difference angle theta_d (degrees) any frame observes: for each frame, half
    the largest angle between a lighting direction that carries >= `POWER_FRACTION` of its
    strongest direction's power and a view direction of the frame (for a pixel whose normal is
    the half vector of the two, theta_d is exactly that half angle). Loads every frame."""
    reach = 0.0
    for i in range(len(frames)):
        f = get_frame(frames, i)
        power = np.abs(f.lighting.weighted).mean(axis=1)
        d = f.lighting.directions[power >= POWER_FRACTION * power.max()]
        v = np.array([[0.0, 0.0, 1.0]]) if f.views is None else np.unique(f.views, axis=0)
        cos = np.clip(d @ v.T, -1.0, 1.0)
        reach = max(reach, 0.5 * math.degrees(math.acos(float(cos.min()))))
    return reach


def frames_basis(frames: Frames) -> Any:
    """The default basis of a multi-frame fit, chosen by how widely the frames observe theta_d.

    * one frame: the single-image default (`reconstruct.bases.DEFAULT_BASIS`, its defaults);
    * frames reaching grazing theta_d (`theta_d_reach` >= `GRAZING_THETA_D_DEG`, e.g. a dome
      with LEDs behind the object): `WIDE_THETA_D_BASIS`, ``halfdiff_td`` with hats in
      theta_d (12.9 deg apart, so a Fresnel rise toward grazing is followed), two hats in
      phi_d, and the microfacet scale floored at cos 0.02 instead of 0.2 (the rim
      pixels that see grazing theta_d have cos theta_o < 0.2; r = 0.1 plastic under overcast
      3.8% -> 2.9%; on noise-free frames, a low floor amplifies rim noise), 7 hats 12.9 deg
      apart on [12.9, 90] deg, constant below (the camera's body keeps the LEDs >= ~20 deg from
      it, so theta_d < 10 deg is unobserved: on the default session a hat at 0 deg left the BRDF
      13-53% low there and the albedo at normal view 2.4% low; docs/benchmarks.md, issue 22),
      and 16 theta_h hats (24 left 46 of 337 coefficients unobserved by the default plan and
      its check predicted a metal of roughness 0.15 11.3% off; 16: 8.1%, the default session's
      albedo within 1.0% at 0-75 deg view either way);
      Hats rather than the cos(b theta_d) terms: those span a Schlick rise
      exactly but are nearly collinear over [0, 90] deg, and SpaRSA did not reach their least-
      squares fit (6.2% / 7.6% against 1.9% / 4.9% for hats on the r = 0.1 plastic, 96 LEDs);
    * otherwise (e.g. the default bench, LEDs in front only, theta_d <= 45 deg):
      `NARROW_THETA_D_BASIS`, ``halfdiff`` with cos(2 b theta_d), b < 4 and cos(2 m phi_d),
      m < 2, which extrapolates smoothly past the theta_d the frames saw.

    Measured on the simulated bench (bench/bench_multiframe_accuracy.py, docs/benchmarks.md).
    The choice is recorded in the fit's BRDF file like any basis (its name and params).
    """
    if len(frames) < 2:
        return make_basis(DEFAULT_BASIS)
    name, params = (
        WIDE_THETA_D_BASIS if theta_d_reach(frames) >= GRAZING_THETA_D_DEG else NARROW_THETA_D_BASIS
    )
    return make_basis(name, **params)


# -- the fit ------------------------------------------------------------------------------------

DEFAULT_LAMBDA_GRID = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)
"""Candidate lambdas for ``lam='auto'``, as fractions of lambda_max (those of
`reconstruct.fit.AUTO_FRACTIONS`, the single-image fit)."""


@dataclass(frozen=True, eq=False)
class MultiFrameFit:
    """Outcome of `fit_frames`.

    coefficients (C, J); results the per-channel `SparsaResult`; lam (C,) the absolute
    lambda used and lambda_fraction the fraction of lambda_max (when chosen that way); choice the
    `ModeChoice` (which mode ran and why); cv_error (C, G) the held-out squared error per
    candidate of ``lambda_grid``, relative to the held-out b^T b and summed over folds (empty
    unless ``lam='auto'``; the fraction with the smallest sum over channels is used for all
    channels); relative_residual (C,)
    ||A x - b|| / ||b|| over all rows; n_frames, n_rows; timings in s (``assemble``, ``solve``).
    """

    basis: Any
    coefficients: np.ndarray
    results: tuple
    lam: np.ndarray
    lambda_fraction: float | None
    choice: ModeChoice
    lambda_grid: tuple
    cv_error: np.ndarray
    relative_residual: np.ndarray
    n_frames: int
    n_rows: int
    n_folds: int
    fold_by: str
    timings: dict
    settings: dict = field(default_factory=dict)

    @property
    def brdf(self):
        """The fit as a `reconstruct.fit.FittedBRDF` (evaluates, renders, saves like a
        single-image fit); its diagnostics carry the multi-frame ones under ``multiframe``."""
        diag = self.diagnostics()
        channels = []
        for summary, rel in zip(diag["channels"], self.relative_residual, strict=True):
            channels.append({**summary, "residual_rel": float(rel)})
        out = {
            "channels": channels,
            "residual_rel": float(np.sqrt(np.mean(self.relative_residual**2))),
            "multiframe": {k: v for k, v in diag.items() if k != "channels"},
        }
        if self.cv_error.size:
            out["auto"] = {
                "fractions": list(self.lambda_grid),
                "holdout_error": self.cv_error.sum(axis=0).tolist(),
                "chosen_fraction": self.lambda_fraction,
            }
        settings = {
            "basis": getattr(self.basis, "name", type(self.basis).__name__),
            "basis_params": dict(getattr(self.basis, "params", {})),
            **self.settings,
            "lambda_kind": "abs" if self.lambda_fraction is None else "fraction",
            "lambda_value": float(self.lam[0])
            if self.lambda_fraction is None
            else self.lambda_fraction,
            "pixels": self.n_rows,
            "frames": self.n_frames,
            "mode": self.choice.mode,
        }
        return FittedBRDF(self.basis, self.coefficients, settings, out)

    def diagnostics(self) -> dict:
        """JSON-able digest: mode and why, lambda choice, residual, per-channel solver summary."""
        return {
            "mode": self.choice.mode,
            "mode_reason": self.choice.reason,
            "stacked_bytes": self.choice.stacked_bytes,
            "memory_limit": self.choice.memory_limit,
            "n_frames": self.n_frames,
            "n_rows": self.n_rows,
            "lambda": [float(v) for v in self.lam],
            "lambda_fraction": self.lambda_fraction,
            "lambda_grid": list(self.lambda_grid),
            "cv_folds": self.n_folds if self.cv_error.size else 0,
            "cv_by": self.fold_by if self.cv_error.size else None,
            "cv_error": self.cv_error.tolist(),
            "relative_residual": [float(v) for v in self.relative_residual],
            "nnz": [int(np.count_nonzero(x)) for x in self.coefficients],
            "channels": [r.summary() for r in self.results],
            "timings_s": dict(self.timings),
            **self.choice.extra,
        }


def _fold_labels(frames: Frames, n_folds: int, fold_by: str) -> np.ndarray:
    labels = []
    for i in range(len(frames)):
        p = get_frame(frames, i).n_pixels
        labels.append(np.full(p, i % n_folds) if fold_by == "frame" else np.arange(p) % n_folds)
    return np.concatenate(labels)


def _penalty(basis: Any) -> np.ndarray:
    pen = getattr(basis, "penalty", None)
    return np.asarray(pen(), dtype=float) if callable(pen) else np.ones(int(basis.n_functions))


def fit_frames(
    frames: Frames,
    basis: Any,
    *,
    lam: Any = "auto",
    mode: str = "auto",
    memory_limit: int | None = None,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    batch_size: int = DEFAULT_BATCH_FRAMES,
    n_folds: int = 4,
    lambda_grid: Sequence[float] = DEFAULT_LAMBDA_GRID,
    tol: float = 1e-6,
    max_iter: int = 5000,
    debias: bool = False,
    client: Any = None,
    progress: Progress | None = None,
    assemble: Callable | None = None,
    nonnegative: bool = True,
) -> MultiFrameFit:
    """Fit BRDF coefficients (C, J) to every frame: one weighted lasso per colour channel,
    ``min 1/2 sum_f w_f ||A_f x - b_f||^2 + lam sum_j penalty_j |x_j|``, solved by SpaRSA.

    ``mode``: ``auto`` (stacked when the stacked A fits in ``memory_limit`` bytes, see
    `choose_mode`), ``stacked`` or ``streamed``. ``client``: a `distributed.Client`; the
    normal equations are then accumulated as Dask tasks (streamed mode). ``lam``: a number,
    ``'FRACTIONmax'`` or ``'auto'`` (K-fold cross-validation over ``lambda_grid`` fractions of
    lambda_max, folds of whole frames when there are >= K frames: held-out lighting).
    ``basis``: a basis object, a registered name (its defaults) or ``'auto'``: chosen from the
    frames by `frames_basis` (how widely they observe theta_d). ``nonnegative``: each channel
    is then refitted with the penalty on rho < 0 (`reconstruct.fit.keep_nonnegative`).
    """
    t0 = time.perf_counter()
    n = len(frames)
    if n == 0:
        raise InputError("multi-frame fit: no frames")
    if isinstance(basis, str):
        basis = frames_basis(frames) if basis == "auto" else make_basis(basis)
    first = get_frame(frames, 0)
    C, J = first.n_channels, int(basis.n_functions)
    n_rows = count_rows(frames)
    kind, value = parse_lambda(lam)
    auto = kind == "auto"
    if auto and n_folds < 2:
        raise ConfigError(f"lambda 'auto' needs >= 2 cross-validation folds, not {n_folds}")
    grid = tuple(float(g) for g in lambda_grid)
    if auto and (not grid or any(not 0 < g < 1 for g in grid)):
        raise ConfigError(f"lambda grid {grid} must be fractions of lambda_max in (0, 1)")
    K = n_folds if auto else 1
    fold_by = fold_rule(n, K)
    if client is not None:
        if mode == "stacked":
            raise ConfigError(
                "multi-frame mode 'stacked' cannot run on a Dask cluster; use 'streamed' or 'auto'"
            )
        choice = choose_mode(
            n_rows, J, C, dtype=dtype, mode="streamed", memory_limit=memory_limit, n_frames=n
        )
        choice = ModeChoice(
            "streamed",
            "Dask scheduler given: normal equations accumulated as Dask tasks; "
            + choice.reason.removeprefix("streamed requested; "),
            choice.stacked_bytes,
            choice.memory_limit,
            n_rows,
            n,
            {"engine": "dask"},
        )
    else:
        choice = choose_mode(
            n_rows, J, C, dtype=dtype, mode=mode, memory_limit=memory_limit, n_frames=n
        )
        choice = ModeChoice(
            choice.mode,
            choice.reason,
            choice.stacked_bytes,
            choice.memory_limit,
            n_rows,
            n,
            {"engine": "local"},
        )
    kw = {"dtype": dtype, "chunk_pixels": chunk_pixels, "assemble": assemble}
    A = b = None
    if choice.mode == "stacked":
        A, b = stack_rows(frames, basis, progress=progress, **kw)
        if auto:
            lab = _fold_labels(frames, K, fold_by)
            folded = FoldedNormalEquations(
                tuple(NormalEquations.from_rows(A[:, lab == k], b[:, lab == k]) for k in range(K)),
                fold_by,
            )
        else:
            folded = None
    elif client is not None:
        folded = accumulate_dask_folds(
            frames, basis, client=client, n_folds=K, batch_size=batch_size, progress=progress, **kw
        )
    else:
        folded = accumulate_folds(
            frames, basis, n_folds=K, batch_size=batch_size, progress=progress, **kw
        )
    total = folded.total if folded is not None else None
    t1 = time.perf_counter()

    weights = _penalty(basis)
    # a basis of non-negative functions is fitted with x >= 0 (rho >= 0 by construction);
    # a signed one gets the penalty refit below
    exact = bool(nonnegative and getattr(basis, "nonnegative", False))
    opts = {"weights": weights, "tol": tol, "max_iter": max_iter, "nonnegative": exact}

    def gram(ne: NormalEquations, c: int) -> Gram:
        return Gram(ne.ata[c], ne.atb[c], float(ne.btb[c]), ne.n_rows)

    cv = np.zeros((C, len(grid))) if auto else np.zeros((C, 0))
    fraction = value if kind == "fraction" else None
    if auto:
        assert folded is not None
        for c in range(C):
            for k in range(K):
                train, held = folded.without(k), folded.folds[k]
                den = float(held.btb[c]) or 1.0
                x = None
                for g in sorted(grid, reverse=True):  # warm-started from the larger lambda
                    x = sparsa(gram=gram(train, c), lambda_fraction=g, x0=x, **opts).x
                    cv[c, grid.index(g)] += held.channel_residual_sq(x, c) / den
        # one fraction for all channels, as the single-image fit does (errors relative per fold)
        fraction = grid[int(np.argmin(cv.sum(axis=0)))]
    results, channel_grams = [], {}
    lam_c = {"lambda_fraction": fraction} if fraction is not None else {"lam": value}
    for c in range(C):
        if A is not None and A.shape[1] >= 2 * J:
            # tall stacked A: iterate on its normal equations (J^2 per product instead of
            # 2 N J, as `reconstruct.fit` does); the residual below still comes from A
            channel_grams[c] = Gram.from_matrix(A[c], b[c])
            r = sparsa(gram=channel_grams[c], debias=debias, **lam_c, **opts)
        elif A is not None:
            r = sparsa(A[c], b[c], debias=debias, **lam_c, **opts)
        else:
            assert total is not None
            r = sparsa(gram=gram(total, c), debias=debias, **lam_c, **opts)
        results.append(r)
    X = np.stack([r.x for r in results])
    nonneg = []
    if nonnegative and not exact:
        for c, r in enumerate(results):
            g = channel_grams.get(c)
            if g is None:
                g = Gram.from_matrix(A[c], b[c]) if A is not None else gram(total, c)
            X[c], d = keep_nonnegative(g, r, basis, {"debias": debias, **opts})
            nonneg.append(d)
    if A is not None:
        res = np.linalg.norm(np.einsum("cpj,cj->cp", A, X) - b, axis=1)
        rel = res / np.maximum(np.linalg.norm(b, axis=1), np.finfo(float).tiny)
        rows_total = A.shape[1]
    else:
        assert total is not None
        rel = total.relative_residual(X)
        rows_total = total.n_rows
    t2 = time.perf_counter()
    return MultiFrameFit(
        basis=basis,
        coefficients=X,
        results=tuple(results),
        lam=np.array([r.lam for r in results]),
        lambda_fraction=fraction,
        choice=choice,
        lambda_grid=grid if auto else (),
        cv_error=cv,
        relative_residual=rel,
        n_frames=n,
        n_rows=int(rows_total),
        n_folds=K,
        fold_by=fold_by,
        timings={"assemble": t1 - t0, "solve": t2 - t1},
        settings={
            "lambda": str(lam),
            "tol": tol,
            "debias": debias,
            "dtype": np.dtype(dtype).name,
            "batch_frames": batch_size,
            "cv_folds": K if auto else 0,
            "nonnegative_penalty": nonneg,
            "nonnegative": "constraint" if exact else ("penalty" if nonnegative else "none"),
        },
    )


__all__ = [
    "DEFAULT_LAMBDA_GRID",
    "GRAZING_THETA_D_DEG",
    "MODES",
    "NARROW_THETA_D_BASIS",
    "WIDE_THETA_D_BASIS",
    "ModeChoice",
    "MultiFrameFit",
    "choose_mode",
    "default_memory_limit",
    "fit_frames",
    "frames_basis",
    "stacked_bytes",
    "theta_d_reach",
]
