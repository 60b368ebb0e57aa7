"""`reconstruct.gram_lasso`: the closed form of a diagonal lasso, the duality-gap certificate on a
rank-deficient system, and SpaRSA from the ADMM warm start stopping at once."""

from __future__ import annotations

import numpy as np

from reconstruct.gram_lasso import gram_gap, lasso_admm, lasso_gram
from reconstruct.sparsa import Gram, sparsa


def test_diagonal_lasso_is_the_soft_threshold():
    # G = diag(d): x_j = sign(g_j) max(|g_j| - lam w_j, 0) / d_j exactly
    d = np.array([1.0, 4.0, 0.25, 9.0, 2.0])
    g = np.array([0.5, -3.0, 0.01, 2.0, -0.05])
    lam_w = np.array([0.1, 0.2, 0.1, 0.5, 0.1])
    btb = 10.0  # >= g^T G^-1 g = 2.95: a consistent system
    x, gap, _, _ = lasso_admm(Gram(np.diag(d), g, btb, 5), lam_w, tol=1e-10)
    expected = np.sign(g) * np.maximum(np.abs(g) - lam_w, 0.0) / d
    assert gap <= 1e-10
    np.testing.assert_allclose(x, expected, rtol=1e-6, atol=1e-12)
    assert x[2] == 0.0 and x[4] == 0.0


def test_rank_deficient_fit_is_certified_and_sparsa_agrees():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(60, 40)) @ np.diag(np.r_[np.ones(30), np.zeros(10)])  # 10 unobserved
    A[:, 29] = A[:, 28] * (1 + 1e-9)  # and two nearly equal columns
    b = A @ rng.normal(size=40) + 0.01 * rng.normal(size=60)
    gram = Gram.from_matrix(A, b)
    w = np.ones(40)
    r = lasso_gram(gram, w, 3e-6)
    assert r.final_gap <= 1e-4
    assert r.iterations <= 5  # SpaRSA from the ADMM answer certifies it at once
    assert np.all(r.x[30:] == 0.0)  # the L1 term keeps unobserved coefficients at 0
    # SpaRSA alone from zero at this lambda: same objective once it converges
    ref = sparsa(gram=gram, lam=r.lam, weights=w, tol=1e-8, max_iter=200_000)
    obj = gram_gap(gram, r.x, r.lam * w)[0]
    assert obj <= ref.final_objective * (1 + 1e-4)
