"""Keep a fitted BRDF non-negative: an active-set quadratic penalty on its negative values.

The bases are signed (cosine factors in theta_d and phi_d, a microfacet scale that grows toward
grazing), so a sparse least-squares fit can dip below zero where the data do not pin the lobe
down: in a single frontal image, at grazing incidence and view together. rho is linear in the
coefficients, rho(s) = G[s] @ x at sample pairs s, so after the plain fit each channel is
refitted (same lambda and L1 weights, warm-started) with ``mu/2 sum_{s in S} (G[s] @ x)^2`` added
to its normal equations, S the samples negative at the current x, until at most
`TARGET_FRACTION` of the samples are negative or `MAX_ROUNDS` rounds have run. It is a penalty,
not a hard constraint: it pulls the negative values to zero, and a remainder can stay (the
plausibility verdict allows 0.5%).

Samples (`sample_pairs`): the hemisphere of outgoing directions (24 x 48, cos-weighted grid of
`reconstruct.plausibility`) at 18 incidences from 2.5 to 87.5 deg, and 60,000 random MERL bin
centres above both horizons (the grid exports and renderers read), fixed seeds; at most
`MAX_ENTRIES` values of G, so large bases get a random subset. ``mu`` = `PENALTY_SCALE` x
trace(A^T A) / sum(G_S^2), whatever the frames' units.

Measured (docs/benchmarks.md, issue 11): a single-image fit of the default session's
environment frame went from 3.6% negative (3.0% on the MERL grid) to 0.12% (0.14%), its novel
lighting error from 1.80% / 3.84% to 1.87% / 2.43%, its residual up by 0.1 point.

Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

from reconstruct.frames import from_spherical, half_diff_to_io
from reconstruct.merl import bin_centres
from reconstruct.plausibility import hemisphere_quadrature
from reconstruct.sparsa import Gram

TARGET_FRACTION = 0.001
MAX_ROUNDS = 8
PENALTY_SCALE = 0.1
MAX_ENTRIES = 4_000_000


@cache
def sample_pairs() -> tuple[np.ndarray, np.ndarray]:
    """(wi, wo) (S, 3) local direction pairs where rho must not be negative (module doc)."""
    wo_q, _ = hemisphere_quadrature(24, 48)
    inc = np.radians(np.linspace(2.5, 87.5, 18))
    wi = [np.broadcast_to(from_spherical(t, 0.0), wo_q.shape) for t in inc]
    wo = [wo_q] * len(inc)
    th, td, pd = (a.reshape(-1) for a in bin_centres())
    pick = np.random.default_rng(7).choice(th.size, size=60_000, replace=False)
    mi, mo = half_diff_to_io(th[pick], td[pick], pd[pick])
    ok = (mi[:, 2] > 0) & (mo[:, 2] > 0)
    wi_all = np.concatenate([*wi, mi[ok]])
    wo_all = np.concatenate([*wo, mo[ok]])
    wi_all.setflags(write=False)
    wo_all.setflags(write=False)
    return wi_all, wo_all


def basis_samples(basis) -> np.ndarray:
    """G (S, J): every basis function at the sample pairs (a fixed random subset of them when
    S x J would exceed `MAX_ENTRIES`)."""
    wi, wo = sample_pairs()
    keep = MAX_ENTRIES // max(1, int(basis.n_functions))
    if wi.shape[0] > keep:
        idx = np.sort(np.random.default_rng(11).choice(wi.shape[0], size=keep, replace=False))
        wi, wo = wi[idx], wo[idx]
    return np.asarray(basis.eval(wi, wo), dtype=float)


def nonnegative_refit(
    gram: Gram,
    x: np.ndarray,
    G: np.ndarray,
    solve: Callable[[Gram, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, dict]:
    """Refit ``x`` (J,) with the penalty on its negative samples (module doc). ``solve(gram,
    x0) -> x`` runs the channel's solver at the same lambda, warm-started at x0. Returns (x,
    diagnostics: rounds, negative fraction of the samples before and after)."""
    before = float(np.mean(G @ x < 0))
    frac, rounds = before, 0
    trace = float(np.trace(gram.ata))
    while frac > TARGET_FRACTION and rounds < MAX_ROUNDS:
        Gs = G[G @ x < 0]
        mu = PENALTY_SCALE * trace / max(float(np.sum(Gs * Gs)), 1e-300)
        x = solve(Gram(gram.ata + mu * (Gs.T @ Gs), gram.atb, gram.btb, gram.n_rows), x)
        frac = float(np.mean(G @ x < 0))
        rounds += 1
    diag = {"rounds": rounds, "negative_before": before, "negative_after": frac,
            "samples": int(G.shape[0])}  # fmt: skip
    return x, diag


__all__ = [
    "MAX_ENTRIES",
    "MAX_ROUNDS",
    "PENALTY_SCALE",
    "TARGET_FRACTION",
    "basis_samples",
    "nonnegative_refit",
    "sample_pairs",
]
