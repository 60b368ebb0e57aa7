"""The sparse BRDF fit: image + normals + lighting -> coefficients of a basis (pure numpy).

One SpaRSA fit per colour channel of ``b[c] = A[c] x[c]`` (`reconstruct.system`), with the
basis' own L1 weights (its prior, ``basis.penalty()``). Lambda is absolute, a fraction of each
channel's lambda_max (``"0.01max"``) or ``"auto"``: a held-out fifth of the pixels picks the
fraction (one for all channels) that predicts them best along a warm-started path, then all
pixels are refitted with it.

`fit_brdf` works from an image; `fit_system` from an assembled A (C, P, J) and b (C, P);
`fit_gram` from per-channel normal equations (multi-frame fits). All return a frozen
`FittedBRDF`, which evaluates like any BRDF model (``eval(wi, wo) -> (..., 3)``), so
`reconstruct.render` takes it.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from reconstruct.bases import DEFAULT_BASIS, make_basis
from reconstruct.colourspace import canonical_space, convert_rgb
from reconstruct.nonnegative import basis_samples, nonnegative_refit
from reconstruct.sparsa import Gram, SparsaResult, parse_lambda, sparsa
from reconstruct.system import assemble, select_pixels
from rig.errors import ConfigError, InputError

#: lambda fractions (of lambda_max) tried by lam="auto", largest first (warm-started path)
AUTO_FRACTIONS = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)
HOLDOUT_FRACTION = 0.2
#: SpaRSA also stops when its best objective falls by less than this fraction over the last
#: `reconstruct.sparsa.OBJECTIVE_WINDOW` iterations (the duality gap is a loose certificate here)
TOL_OBJECTIVE = 1e-7
PATIENCE = 2  # lam='auto' stops the path after this many fractions without improvement
EVAL_BLOCK = 1 << 22  # basis values evaluated at once in FittedBRDF.eval

Progress = Callable[[str, int, int], object]


@dataclass(frozen=True, eq=False)
class FittedBRDF:
    """A fitted BRDF: ``rho(wi, wo) = basis.eval(wi, wo) @ coefficients[c]`` in 1/sr.

    basis: a basis object (`reconstruct.bases`); coefficients (C, J), C = 3 (or 1: grey);
    settings and diagnostics: JSON-able dicts (what was asked; what happened per channel);
    colour_space: the linear RGB space of the coefficients (`reconstruct.colourspace.SPACES`):
    the space of the images and lighting it was fitted from.
    """

    basis: Any
    coefficients: np.ndarray
    settings: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    colour_space: str = "linear-sRGB"

    def __post_init__(self):
        c = np.atleast_2d(np.asarray(self.coefficients, dtype=float))
        if c.ndim != 2 or c.shape[1] != self.basis.n_functions or c.shape[0] not in (1, 3):
            raise InputError(
                f"fitted BRDF: coefficients of shape {np.shape(self.coefficients)} do not match "
                f"basis {self.basis.name!r} with {self.basis.n_functions} functions; "
                "expected (3, J) or (1, J)"
            )
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(
            self, "colour_space", canonical_space(self.colour_space, who="fitted BRDF")
        )

    def in_space(self, space: str) -> FittedBRDF:
        """The same BRDF with its coefficients in linear RGB ``space`` (exact: rho is linear in
        the coefficients, so converting every function's RGB weights converts rho)."""
        space = canonical_space(space, who="fitted BRDF")
        if space == self.colour_space:
            return self
        coef = convert_rgb(self.coefficients.T, self.colour_space, space).T
        return replace(self, coefficients=coef, colour_space=space)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """rho (..., 3) in 1/sr at local directions wi, wo (..., 3); 0 below the horizon."""
        wi, wo = np.broadcast_arrays(np.asarray(wi, float), np.asarray(wo, float))
        lead = wi.shape[:-1]
        fi, fo = wi.reshape(-1, 3), wo.reshape(-1, 3)
        out = np.empty((fi.shape[0], 3))
        step = max(1, EVAL_BLOCK // self.basis.n_functions)
        coef = np.broadcast_to(self.coefficients, (3, self.coefficients.shape[1]))
        for s in range(0, fi.shape[0], step):
            out[s : s + step] = self.basis.eval(fi[s : s + step], fo[s : s + step]) @ coef.T
        return out.reshape(*lead, 3)

    @property
    def nnz(self) -> list[int]:
        return [int(np.count_nonzero(c)) for c in self.coefficients]


def flatten_measurements(
    image: np.ndarray, normals: np.ndarray, views: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Masked pixels of an image: (b (P, 3), normals (P, 3), views (P, 3) | None, flat index (P,)).

    image (H, W, 3) with normals (H, W, 3) (mask: normal length >= 0.5), or already (P, 3) each.
    """
    img = np.asarray(image, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    if img.ndim < 2 or img.shape[-1] != 3:
        raise InputError(f"image: shape {img.shape}; expected (H, W, 3) or (P, 3) RGB")
    if nrm.shape != img.shape:
        raise InputError(f"normals: shape {nrm.shape} does not match the image {img.shape}")
    img, nrm = img.reshape(-1, 3), nrm.reshape(-1, 3)
    vw = None
    if views is not None:
        vw = np.asarray(views, dtype=float)
        if vw.shape == (3,):
            vw = np.broadcast_to(vw, np.shape(normals))
        if vw.shape != np.shape(normals):
            raise InputError(f"views: shape {vw.shape} does not match the normals")
        vw = vw.reshape(-1, 3)
    length = np.linalg.norm(np.nan_to_num(nrm, nan=0.0), axis=1)
    idx = np.flatnonzero(length >= 0.5)
    if idx.size == 0:
        raise InputError("normals: the mask is empty (no normal has length >= 0.5)")
    if not np.all(np.isfinite(nrm[idx])):
        raise InputError("normals: contain NaN or infinite values inside the mask")
    b = img[idx]
    bad = ~np.all(np.isfinite(b), axis=1)
    if np.any(bad):
        raise InputError(
            f"image: {int(bad.sum())} pixels inside the mask are NaN or infinite; "
            "expected finite linear radiance"
        )
    return b, nrm[idx], None if vw is None else vw[idx], idx


def _basis(basis, basis_params):
    if isinstance(basis, str):
        return make_basis(basis, **(basis_params or {}))
    if basis_params:
        raise ConfigError("fit: basis_params are only allowed with a basis given by name")
    return basis


def _lam_spec(lam) -> tuple[str, float]:
    return parse_lambda(lam)


def fit_brdf(
    image: np.ndarray,
    normals: np.ndarray,
    lighting,
    *,
    views: np.ndarray | None = None,
    basis=DEFAULT_BASIS,
    basis_params: dict | None = None,
    lam="auto",
    pixels=None,
    dtype=np.float64,
    rng=None,
    tol: float = 1e-4,
    debias: bool = False,
    progress: Progress | None = None,
    nonnegative: bool = True,
    assemble_rows: Callable | None = None,
) -> FittedBRDF:
    """Fit a BRDF to one image (H, W, 3) (or (P, 3)) of linear radiance, world normals of the
    same shape, under ``lighting`` (Environment / PointLights), views None (orthographic) or
    world view directions. ``pixels``: None (all masked pixels), an int (random subset), or an
    index array into the masked pixels. ``progress(stage, advance, total)`` is called during
    assembly ("assemble", rows) and solving ("solve", fits). ``assemble_rows``: another
    assembly with `reconstruct.system.assemble`'s arguments (e.g. through a reflectance map)."""
    b_all, n_all, v_all, _ = flatten_measurements(image, normals, views)
    basis = _basis(basis, basis_params)
    _lam_spec(lam)
    gen = np.random.default_rng(rng)
    idx = select_pixels(b_all.shape[0], pixels, gen)
    n_rows = idx.size
    hook = None if progress is None else (lambda k: progress("assemble", k, n_rows))
    A = (assemble_rows or assemble)(basis, n_all[idx], None if v_all is None else v_all[idx],
                                    lighting, dtype=dtype, progress=hook)  # fmt: skip
    fitted = fit_system(A, b_all[idx].T, basis, lam=lam, rng=gen, tol=tol, debias=debias,
                        progress=progress, nonnegative=nonnegative)  # fmt: skip
    settings = dict(fitted.settings)
    settings.update(
        {"pixels_masked": int(b_all.shape[0]), "dtype": np.dtype(dtype).name, "views": (
            "orthographic" if views is None else "given")}
    )  # fmt: skip
    return FittedBRDF(fitted.basis, fitted.coefficients, settings, fitted.diagnostics)


def fit_system(
    A: np.ndarray,
    b: np.ndarray,
    basis,
    *,
    lam="auto",
    rng=None,
    tol: float = 1e-4,
    debias: bool = False,
    progress: Progress | None = None,
    nonnegative: bool = True,
) -> FittedBRDF:
    """Fit from an assembled system: A (C, P, J) (C = 1: the same A for every channel) and
    b (3, P) (or (C, P)). One SpaRSA fit per channel with ``basis.penalty()`` as L1 weights;
    ``nonnegative``: then `keep_nonnegative` (the penalty of `reconstruct.nonnegative`)."""
    A = np.asarray(A)
    b = np.asarray(b, dtype=float)
    if A.ndim != 3 or b.ndim != 2 or A.shape[1] != b.shape[1] or A.shape[0] not in (1, b.shape[0]):
        raise InputError(
            f"fit: A {A.shape} and b {b.shape} do not match; expected (C, P, J), (C, P)"
        )
    if A.shape[2] != basis.n_functions:
        raise InputError(f"fit: A has {A.shape[2]} columns, basis has {basis.n_functions}")
    kind, value = _lam_spec(lam)
    weights = basis.penalty()
    C = b.shape[0]
    gen = np.random.default_rng(rng)
    diag: dict = {"channels": []}
    if kind == "auto":
        fraction, curve = _choose_fraction(A, b, weights, gen, tol, debias, progress)
        kind, value = "fraction", fraction
        diag["auto"] = {"fractions": list(AUTO_FRACTIONS), "holdout_error": curve,
                        "chosen_fraction": fraction}  # fmt: skip
    coefs = []
    for c in range(C):
        Ac = A[c if A.shape[0] > 1 else 0].astype(float, copy=False)
        spec = f"{value}max" if kind == "fraction" else value
        kw = {"lam": spec, "weights": weights, "tol": tol, "tol_objective": TOL_OBJECTIVE,
              "debias": debias}  # fmt: skip
        if _use_gram(Ac):
            res = sparsa(gram=Gram.from_matrix(Ac, b[c]), **kw)
        else:
            res = sparsa(Ac, b[c], **kw)
        x = res.x
        summary = res.summary()
        if nonnegative:
            x, summary["nonnegative"] = keep_nonnegative(Gram.from_matrix(Ac, b[c]), res, basis, kw)
        coefs.append(x)
        summary["residual_rel"] = _rel(Ac @ x, b[c])
        diag["channels"].append(summary)
        if progress is not None:
            progress("solve", 1, C)
    diag["residual_rel"] = _rel(np.stack([A[c if A.shape[0] > 1 else 0] @ coefs[c] for c in
                                          range(C)]), b)  # fmt: skip
    settings = {
        "basis": basis.name, "basis_params": basis.params, "lambda": str(lam),
        "lambda_kind": kind, "lambda_value": value, "pixels": int(b.shape[1]),
        "tol": tol, "debias": debias,
    }  # fmt: skip
    return FittedBRDF(basis, np.stack(coefs), settings, diag)


def keep_nonnegative(gram: Gram, res: SparsaResult, basis, kw: dict) -> tuple[np.ndarray, dict]:
    """One channel refitted by `reconstruct.nonnegative.nonnegative_refit` at the absolute
    lambda ``res`` ended with and the other SpaRSA options ``kw``."""
    opts = {k: v for k, v in kw.items() if k not in ("lam", "lambda_fraction")}

    def solve(g: Gram, x0: np.ndarray) -> np.ndarray:
        return sparsa(gram=g, lam=float(res.lam), x0=x0, **opts).x

    return nonnegative_refit(gram, res.x, _samples(basis), solve)


def _samples(basis) -> np.ndarray:
    """`reconstruct.nonnegative.basis_samples`, kept for the last basis used."""
    key = (basis.name, json.dumps(basis.params, sort_keys=True, default=str))
    if _SAMPLES.get("key") != key:
        _SAMPLES.update(key=key, G=basis_samples(basis))
    return _SAMPLES["G"]


_SAMPLES: dict = {}


def fit_gram(
    grams: Sequence[Gram],
    basis,
    *,
    lam="0.001max",
    tol: float = 1e-4,
    debias: bool = False,
) -> FittedBRDF:
    """Fit from per-channel normal equations (one `Gram` per colour channel, or one for all).
    ``lam`` absolute or a fraction of lambda_max ('auto' needs pixels: use `fit_system`)."""
    kind, value = _lam_spec(lam)
    if kind == "auto":
        raise ConfigError("fit: lambda='auto' needs held-out pixels; give a value or 'Fmax'")
    grams = list(grams)
    if len(grams) not in (1, 3):
        raise InputError(f"fit: {len(grams)} normal-equation sets; expected 1 or 3 (RGB)")
    weights = basis.penalty()
    coefs, diag = [], {"channels": []}
    for g in grams:
        res = sparsa(
            gram=g, lam=lam, weights=weights, tol=tol, tol_objective=TOL_OBJECTIVE, debias=debias
        )
        coefs.append(res.x)
        s = res.summary()
        loss = 0.5 * (res.x @ g.ata @ res.x) - res.x @ g.atb + 0.5 * g.btb
        s["residual_rel"] = float(np.sqrt(max(0.0, 2 * loss) / g.btb)) if g.btb > 0 else 0.0
        diag["channels"].append(s)
    settings = {
        "basis": basis.name, "basis_params": basis.params, "lambda": str(lam),
        "lambda_kind": kind, "lambda_value": value, "pixels": int(grams[0].n_rows),
        "tol": tol, "debias": debias,
    }  # fmt: skip
    diag["residual_rel"] = float(np.mean([c["residual_rel"] for c in diag["channels"]]))
    return FittedBRDF(basis, np.stack(coefs), settings, diag)


def _use_gram(A: np.ndarray) -> bool:
    """Solve on the normal equations when A is tall: each iteration then costs J^2, not 2 P J."""
    return A.shape[0] >= 2 * A.shape[1]


def _rel(pred: np.ndarray, ref: np.ndarray) -> float:
    den = float(np.linalg.norm(ref))
    return float(np.linalg.norm(pred - ref) / den) if den > 0 else 0.0


def _choose_fraction(A, b, weights, gen, tol, debias, progress):
    """The fraction of lambda_max with the smallest held-out error (summed over channels),
    along a warm-started path from large to small lambda that stops once the error has risen
    for `PATIENCE` consecutive fractions. Returns (fraction, errors per fraction tried)."""
    P, C = b.shape[1], b.shape[0]
    if P < 10:
        raise InputError(f"fit: lambda='auto' needs at least 10 pixels, got {P}")
    perm = gen.permutation(P)
    n_val = max(1, round(HOLDOUT_FRACTION * P))
    val, train = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    problems = []
    for c in range(C):
        Ac = A[c if A.shape[0] > 1 else 0].astype(float, copy=False)
        At = Ac[train]
        gram = Gram.from_matrix(At, b[c, train]) if _use_gram(At) else None
        problems.append((At, b[c, train], gram, Ac[val], b[c, val]))
    x0: list = [None] * C
    errors: list[float] = []
    total = C * len(AUTO_FRACTIONS)
    for f in AUTO_FRACTIONS:
        err = 0.0
        for c, (At, bt, gram, Av, bv) in enumerate(problems):
            kw = {"gram": gram} if gram is not None else {"A": At, "b": bt}
            res: SparsaResult = sparsa(**kw, lam=f"{f}max", weights=weights, tol=tol,
                                       tol_objective=TOL_OBJECTIVE, debias=debias, x0=x0[c])  # fmt: skip
            x0[c] = res.x
            r = Av @ res.x - bv
            err += float(r @ r) / (float(bv @ bv) or 1.0)
            if progress is not None:
                progress("lambda", 1, total)
        errors.append(err)
        best = int(np.argmin(errors))
        if len(errors) - 1 - best >= PATIENCE:
            break
    if progress is not None and len(errors) < len(AUTO_FRACTIONS):
        progress("lambda", total - C * len(errors), total)
    return AUTO_FRACTIONS[int(np.argmin(errors))], errors


__all__ = [
    "AUTO_FRACTIONS",
    "FittedBRDF",
    "fit_brdf",
    "fit_gram",
    "fit_system",
    "flatten_measurements",
]
