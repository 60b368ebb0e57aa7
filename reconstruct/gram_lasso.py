"""The weighted lasso of a small system in Gram form, solved to a duality-gap certificate.

``min 1/2 x^T G x - g^T x + btb / 2 + lam sum_j w_j |x_j|`` with G = A^T A of J unknowns (a few
hundred). At the tiny lambda of a near-least-squares fit (e.g. 3e-6 lambda_max) on a
rank-deficient G (unobserved coefficients), SpaRSA's BB steps crawl: 5000 iterations leave a
relative gap of 0.3-0.9 (docs/benchmarks.md, issue 13). ADMM (Boyd, Parikh, Chu, Peleato,
Eckstein 2011, "Distributed optimization ... ADMM", section 6.4, the lasso) does not care about
the conditioning: its x-step is (G + rho I)^-1 (g + rho (z - u)), here from one
eigendecomposition of G (J^3 once, then 2 J^2 per iteration, compiled with numba), with rho rebalanced between the
primal and dual residuals (their section 3.4.1). It stops at SpaRSA's own certificate
(`reconstruct.kernels.lasso_gap`, the residual-scaled dual point), and `lasso_gram` hands the
result to `reconstruct.sparsa.sparsa` as its warm start, so the answer is SpaRSA's, certified.

Pure numpy; the variables are column-scaled (unit diagonal) as SpaRSA's are.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from reconstruct.kernels import lasso_gap
from reconstruct.sparsa import Gram, SparsaResult, sparsa

RHO = 1e-4
"""Initial ADMM penalty on the unit-diagonal system (the best of 1e-2, 1e-4, 1e-6 on the
default plan's fits)."""
CHECK_EVERY = 50
"""Iterations between gap checks and rho rebalancing (50: 1.4-1.7x fewer seconds than 10 on
the 385-coefficient fits of the default plan plus a ring)."""


def gram_gap(gram: Gram, x: np.ndarray, lam_w: np.ndarray) -> tuple[float, float]:
    """(objective, relative duality gap) of x (J,) for the lasso of ``gram`` with per-coefficient
    penalties lam_w (J,) (`reconstruct.kernels.lasso_gap`, SpaRSA's certificate)."""
    u = gram.ata @ x
    loss = max(0.0, 0.5 * (x @ u - 2.0 * gram.atb @ x + gram.btb))
    return lasso_gap(gram.atb, float(gram.btb), x, loss, u - gram.atb, lam_w)


def lasso_admm(
    gram: Gram,
    lam_w: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    tol: float = 1e-4,
    max_iter: int = 20000,
    dual0: np.ndarray | None = None,
) -> tuple[np.ndarray, float, int, np.ndarray]:
    """ADMM for the lasso of ``gram`` with penalties lam_w (J,) (module doc), warm-started at x0
    (J,) and the dual dual0 (J,) of an earlier call. Returns (x, relative duality gap,
    iterations, dual); stops once the gap <= tol."""
    colnorm = np.sqrt(np.clip(np.diag(gram.ata), 0.0, None))
    scale = np.where(colnorm > 0, colnorm, 1.0)
    G = gram.ata / np.outer(scale, scale)
    g = gram.atb / scale
    lw = np.asarray(lam_w, dtype=float) / scale
    ev, V = np.linalg.eigh(G)
    ev = np.clip(ev, 0.0, None)
    Vg = V.T @ g
    z = np.zeros_like(g) if x0 is None else np.asarray(x0, dtype=float) * scale
    u = np.zeros_like(g) if dual0 is None else np.asarray(dual0, dtype=float) * scale / RHO
    z, u, rho, gap, it = _admm_loop(
        G, g, float(gram.btb), np.ascontiguousarray(V), ev, Vg, lw, z, u,
        RHO, float(tol), int(max_iter), CHECK_EVERY,
    )  # fmt: skip
    return z / scale, float(gap), int(it), rho * u / scale


@njit(cache=True)
def _admm_loop(G, g, btb, V, ev, Vg, lw, z, u, rho, tol, max_iter, check_every):
    """The ADMM iterations of `lasso_admm` (unit-diagonal variables): (z, u, rho, gap, it)."""
    Vt = np.ascontiguousarray(V.T)
    gap, it = 1.0, 0
    while it < max_iter:
        z_old = z
        x = np.dot(V, (Vg + rho * np.dot(Vt, z - u)) / (ev + rho))
        v = x + u
        z = np.sign(v) * np.maximum(np.abs(v) - lw / rho, 0.0)
        u = u + x - z
        it += 1
        if it % check_every:
            continue
        q = np.dot(G, z)
        loss = max(0.0, 0.5 * (np.dot(z, q) - 2.0 * np.dot(g, z) + btb))
        gap = lasso_gap(g, btb, z, loss, q - g, lw)[1]
        if gap <= tol:
            break
        primal, dual = np.linalg.norm(x - z), rho * np.linalg.norm(z - z_old)
        if primal > 10.0 * dual:
            rho, u = 2.0 * rho, u / 2.0
        elif dual > 10.0 * primal:
            rho, u = rho / 2.0, 2.0 * u
    return z, u, rho, gap, it


def lasso_gram(
    gram: Gram,
    weights: np.ndarray,
    lambda_fraction: float,
    x0: np.ndarray | None = None,
    *,
    tol: float = 1e-4,
    max_iter: int = 20000,
    state: dict | None = None,
) -> SparsaResult:
    """`reconstruct.sparsa.sparsa` (Gram form, lam = lambda_fraction x lambda_max, L1 weights
    ``weights``) warm-started at the `lasso_admm` solution from x0: SpaRSA then stops at its
    first iterations with the gap <= tol, or continues from there (up to its 5000 iterations)
    where ADMM did not reach it. ``state``: a dict carried between calls on related systems
    (the ADMM dual is warm-started from it and stored in it)."""
    w = np.asarray(weights, dtype=float)
    lam = lambda_fraction * float(np.max(np.abs(gram.atb) / w))
    state = {} if state is None else state
    x, _, state["iterations"], state["dual"] = lasso_admm(
        gram, lam * w, x0, tol=tol, max_iter=max_iter, dual0=state.get("dual")
    )
    return sparsa(gram=gram, lam=lam, weights=w, tol=tol, x0=x)


__all__ = ["CHECK_EVERY", "RHO", "gram_gap", "lasso_admm", "lasso_gram"]
