"""SpaRSA for the weighted lasso ``min_x 1/2 ||A x - b||^2 + lam sum_j w_j |x_j|`` (numba loop).

Wright, Nowak & Figueiredo, "Sparse reconstruction by separable approximation", IEEE TSP 2009
(and their SpaRSA.m 2.0), as NOTES.md summarises (the iterations run compiled, in
`reconstruct.kernels.sparsa_loop`; this module validates, scales, debiases and reports):

* step ``x+ = S(x - g / alpha, lam w / alpha)``, g = A^T (A x - b), S the soft threshold;
* alpha from Barzilai-Borwein, ``||A dx||^2 / ||dx||^2``, clipped to [1e-30, 1e30], reset to 1 at
  each continuation stage; a rejected trial doubles alpha; one product with A (or A^T A) per
  trial, whose result updates the residual (or A^T A x);
* safeguarded non-monotone acceptance: ``phi(x+) <= max(last M = 5 objectives)
  - sigma / 2 alpha ||dx||^2``, sigma = 0.01;
* continuation: x = 0 is optimal for lam >= lam_max = ||A^T b / w||_inf; stages use
  ``lam_k = max(lam, 0.2 ||A^T r / w||_inf)``, warm-started;
* stop on the relative duality gap (primal - dual) / primal <= tol (the dual point is the
  residual scaled into the dual feasible set), or on the relative objective change over the
  last iterations (``tol_objective``), or when the objective stops changing;
* optional debiasing: conjugate gradients on the least squares restricted to the support;
* column scaling: the problem is solved in z = s x with s_j = ||A_j|| (unit columns, the weights
  become w_j / s_j), which is the same problem, better conditioned.

The input is either the matrix (``A`` (n, J), ``b`` (n,)) or only the normal equations, a `Gram`
(A^T A (J, J), A^T b (J,), b^T b): every quantity above, the duality gap included, is a function
of those, so multi-frame fits can stream A^T A without ever holding A.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from reconstruct.blas import narrow_product_threads
from reconstruct.kernels import (
    STOP_GAP,
    STOP_MAX_ITER,
    STOP_OBJECTIVE,
    lasso_gap,
    nonneg_lasso_gap,
    sparsa_loop,
)
from rig.errors import ConfigError, InputError

_STOP_REASONS = {STOP_MAX_ITER: "max_iter", STOP_GAP: "gap", STOP_OBJECTIVE: "objective"}

M_NONMONOTONE = 5
SIGMA = 0.01
ALPHA_MIN, ALPHA_MAX = 1e-30, 1e30
CONTINUATION_FACTOR = 0.2
OBJECTIVE_WINDOW = 10
#: `SparsaResult.summary` keeps at most this many points of the per-iteration history
HISTORY_POINTS = 200


@dataclass(frozen=True, eq=False)
class Gram:
    """Normal equations of a least-squares problem: ata = A^T A (J, J), atb = A^T b (J,),
    btb = b^T b, n_rows = rows of A (informational)."""

    ata: np.ndarray
    atb: np.ndarray
    btb: float
    n_rows: int = 0

    def __post_init__(self):
        ata = np.asarray(self.ata, dtype=float)
        atb = np.asarray(self.atb, dtype=float).reshape(-1)
        if ata.ndim != 2 or ata.shape[0] != ata.shape[1] or ata.shape[0] != atb.shape[0]:
            raise InputError(
                f"Gram: A^T A {ata.shape} and A^T b {atb.shape} do not match; expected (J, J), (J,)"
            )
        if not (np.all(np.isfinite(ata)) and np.all(np.isfinite(atb)) and math.isfinite(self.btb)):
            raise InputError("Gram: contains NaN or infinite values")
        object.__setattr__(self, "ata", ata)
        object.__setattr__(self, "atb", atb)
        object.__setattr__(self, "btb", float(self.btb))

    @classmethod
    def from_matrix(cls, A: np.ndarray, b: np.ndarray) -> Gram:
        """Normal equations of A (n, J), b (n,) (a narrow A on one BLAS thread:
        `reconstruct.blas`)."""
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float)
        with narrow_product_threads(A.shape[-1]):
            return cls(A.T @ A, A.T @ b, float(b @ b), A.shape[0])

    def __add__(self, other: Gram) -> Gram:
        return Gram(
            self.ata + other.ata, self.atb + other.atb, self.btb + other.btb,
            self.n_rows + other.n_rows,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class SparsaResult:
    """Outcome of `sparsa`: coefficients x (J,); objective, relative duality gap and non-zero
    count after every iteration of every continuation stage, all measured at the final lam
    (arrays of length ``iterations``; one entry, for x = 0, when lam >= lam_max and no
    iteration ran); why it stopped; total iterations; the penalty lam used and lam_max (x = 0
    for lam >= lam_max). The history is that of the SpaRSA iterate (before any debiasing)."""

    x: np.ndarray
    objective: np.ndarray
    gap: np.ndarray
    nnz: np.ndarray
    stop_reason: str
    iterations: int
    lam: float
    lam_max: float
    debiased: bool

    @property
    def final_objective(self) -> float:
        return float(self.objective[-1]) if len(self.objective) else float("nan")

    @property
    def final_gap(self) -> float:
        return float(self.gap[-1]) if len(self.gap) else float("nan")

    @property
    def iteration(self) -> np.ndarray:
        """Iteration number of each history entry (1..iterations; 0 for the x = 0 shortcut)."""
        n = len(self.objective)
        return np.arange(self.iterations - n + 1, self.iterations + 1)

    def history(self, max_points: int = HISTORY_POINTS) -> dict:
        """The per-iteration history as plain lists, evenly downsampled to at most
        ``max_points`` entries (the first and the last always kept): {"iteration": [int],
        "objective": [float], "gap": [float], "nnz": [int]}."""
        n = len(self.objective)
        if max_points < 2:
            raise ConfigError(f"sparsa history: max_points={max_points} must be >= 2")
        idx = np.unique(np.round(np.linspace(0, n - 1, min(n, max_points))).astype(int))
        return {
            "iteration": [int(v) for v in self.iteration[idx]],
            "objective": [float(v) for v in self.objective[idx]],
            "gap": [float(v) for v in self.gap[idx]],
            "nnz": [int(v) for v in self.nnz[idx]],
        }

    def summary(self) -> dict:
        """JSON-able digest: final values and the downsampled `history` (plain lists)."""
        return {
            "stop_reason": self.stop_reason,
            "iterations": self.iterations,
            "lambda": self.lam,
            "lambda_max": self.lam_max,
            "objective": self.final_objective,
            "relative_gap": self.final_gap,
            "nnz": int(np.count_nonzero(self.x)),
            "debiased": self.debiased,
            "history": self.history(),
        }


_FRACTION = re.compile(r"^\s*([0-9.eE+-]+)\s*max\s*$")


def parse_lambda(spec) -> tuple[str, float]:
    """('abs', value), ('fraction', f) or ('auto', nan) from a float, '0.01max' or 'auto'."""
    if isinstance(spec, str):
        s = spec.strip().lower()
        if s == "auto":
            return "auto", float("nan")
        m = _FRACTION.match(s)
        try:
            value = float(m.group(1)) if m else float(s)
        except ValueError:
            value = float("nan")
        kind = "fraction" if m else "abs"
    else:
        kind = "abs"
        try:
            value = float(spec)
        except (TypeError, ValueError):
            value = float("nan")
    if not math.isfinite(value) or value < 0:
        raise ConfigError(
            f"lambda: {spec!r} is not allowed; use a number >= 0, a fraction of lambda_max such "
            "as '0.01max', or 'auto'"
        )
    return kind, value


class _Operator:
    """The problem in the column-scaled variables: the matrix A (or the Gram A^T A), A^T b and
    b^T b that the compiled loop (`reconstruct.kernels.sparsa_loop`) works on."""

    def __init__(self, A, b, gram: Gram | None, scale: np.ndarray):
        self.scale = scale
        if gram is None:
            self.A = A / scale[None, :]
            self.b = b
            self.btb = float(b @ b)
            self.atb = self.A.T @ b
        else:
            self.A = None
            self.G = gram.ata / np.outer(scale, scale)
            self.atb = gram.atb / scale
            self.btb = gram.btb


def sparsa(
    A: np.ndarray | None = None,
    b: np.ndarray | None = None,
    *,
    gram: Gram | None = None,
    lam=None,
    lambda_fraction: float | None = None,
    weights: np.ndarray | None = None,
    tol: float = 1e-4,
    tol_objective: float | None = None,
    max_iter: int = 5000,
    continuation: bool = True,
    debias: bool = False,
    x0: np.ndarray | None = None,
    scale_columns: bool = True,
    nonnegative: bool = False,
) -> SparsaResult:
    """Solve ``min 1/2 ||A x - b||^2 + lam sum_j weights_j |x_j|`` by SpaRSA.

    Give ``A`` (n, J) and ``b`` (n,), or ``gram``. ``lam``: absolute (float) or a fraction of
    lam_max as a string ``'0.01max'``; or ``lambda_fraction=``. ``weights`` (J,) > 0: per
    coefficient L1 weights (default 1). ``tol``: relative duality gap to stop at.
    ``tol_objective``: also stop (reason "objective") once the objective has fallen by less than
    this fraction over the last `OBJECTIVE_WINDOW` iterations (the best objective so far;
    intermediate continuation stages use max(tol_objective, 1e-3)). The
    residual-scaled dual point is a loose certificate at small lambda (the objective can be
    within 1e-9 of optimal while the gap still reads 1e-3), so fits use both.
    ``nonnegative``: solve the non-negative lasso (x >= 0): every step is the projected soft
    threshold ``x+ = max(0, x - g / alpha - lam w / alpha)``, lam_max = max_j (A^T b)_j / w_j,
    the duality gap is the one-sided one (`reconstruct.kernels.nonneg_lasso_gap`); a debiased x
    is clipped at 0.
    """
    if gram is None:
        if A is None or b is None:
            raise ConfigError("sparsa: give either A and b, or gram")
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float).reshape(-1)
        if A.ndim != 2 or A.shape[0] != b.shape[0]:
            raise InputError(f"sparsa: A {A.shape} and b {b.shape} do not match; expected (n, J)")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise InputError("sparsa: A or b contains NaN or infinite values")
        J = A.shape[1]
        colnorm = np.linalg.norm(A, axis=0)
    else:
        if A is not None or b is not None:
            raise ConfigError("sparsa: give either A and b, or gram, not both")
        J = gram.atb.shape[0]
        colnorm = np.sqrt(np.clip(np.diag(gram.ata), 0.0, None))
    w = np.ones(J) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (J,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ConfigError(f"sparsa: weights must be {J} finite numbers > 0")
    if not (0 < tol < 1):
        raise ConfigError(f"sparsa: tol={tol} must lie in (0, 1)")
    if tol_objective is not None and not (0 < tol_objective < 1):
        raise ConfigError(f"sparsa: tol_objective={tol_objective} must be None or lie in (0, 1)")
    # column scaling (a zero column stays zero and, with scale 1, its coefficient stays 0)
    scale = np.where(colnorm > 0, colnorm, 1.0) if scale_columns else np.ones(J)
    op = _Operator(A, b, gram, scale)
    lam_w_unit = w / scale  # weights in scaled variables
    dead = colnorm == 0
    if nonnegative:
        lam_max = float(max(0.0, np.max(op.atb / lam_w_unit))) if J else 0.0
    else:
        lam_max = float(np.max(np.abs(op.atb) / lam_w_unit)) if J else 0.0
    gap_of = nonneg_lasso_gap if nonnegative else lasso_gap

    if lambda_fraction is not None:
        if lam is not None:
            raise ConfigError("sparsa: give lam or lambda_fraction, not both")
        kind, value = parse_lambda(f"{lambda_fraction}max")
    elif lam is None:
        raise ConfigError("sparsa: lam is required (a number, 'FRACTIONmax')")
    else:
        kind, value = parse_lambda(lam)
    if kind == "auto":
        raise ConfigError("sparsa: lam='auto' is chosen by the fit layer (reconstruct.fit)")
    lam_final = value * lam_max if kind == "fraction" else value

    z = np.zeros(J) if x0 is None else np.asarray(x0, dtype=float).reshape(J) * scale
    z[dead] = 0.0
    if nonnegative:
        z = np.maximum(z, 0.0)
    if lam_final >= lam_max and x0 is None:  # x = 0 is optimal: residual b, gradient -A^T b
        p, gp = gap_of(op.atb, op.btb, z, 0.5 * op.btb, -op.atb, lam_final * lam_w_unit)
        return SparsaResult(
            np.zeros(J), np.array([p]), np.array([gp]), np.array([0]), "zero", 0,
            lam_final, lam_max, False,
        )  # fmt: skip

    M = op.G if op.A is None else op.A
    z, objs, gaps, nnzs, iterations, code = sparsa_loop(
        op.A is None, np.ascontiguousarray(M), np.zeros(0) if op.A is None else op.b,
        op.atb, op.btb, lam_w_unit, float(lam_final), dead, z, float(tol),
        -1.0 if tol_objective is None else float(tol_objective), int(max_iter), bool(continuation),
        M_NONMONOTONE, SIGMA, ALPHA_MIN, ALPHA_MAX, CONTINUATION_FACTOR, OBJECTIVE_WINDOW,
        bool(nonnegative),
    )  # fmt: skip
    stop = _STOP_REASONS[code]

    if debias and np.any(z != 0):
        z = _debias(op, z)
        if nonnegative:
            z = np.maximum(z, 0.0)
    x = z / scale
    return SparsaResult(
        x, objs.copy(), gaps.copy(), nnzs.astype(int), stop, int(iterations),
        float(lam_final), lam_max, bool(debias),
    )  # fmt: skip


def _debias(op: _Operator, z: np.ndarray, max_iter: int = 200, tol: float = 1e-10) -> np.ndarray:
    """Least squares on the support of z by conjugate gradients (warm start at z)."""
    support = z != 0
    if op.A is not None:
        As = op.A[:, support]

        def normal(v):
            return As.T @ (As @ v)

        rhs = op.atb[support]
    else:
        Gs = op.G[np.ix_(support, support)]

        def normal(v):
            return Gs @ v

        rhs = op.atb[support]
    x = z[support].copy()
    r = rhs - normal(x)
    p = r.copy()
    rr = float(r @ r)
    r0 = math.sqrt(float(rhs @ rhs)) or 1.0
    for _ in range(max_iter):
        if math.sqrt(rr) <= tol * r0:
            break
        q = normal(p)
        pq = float(p @ q)
        if pq <= 0:
            break
        a = rr / pq
        x += a * p
        r -= a * q
        rr_new = float(r @ r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    out = np.zeros_like(z)
    out[support] = x
    return out


__all__ = ["Gram", "SparsaResult", "parse_lambda", "sparsa"]
