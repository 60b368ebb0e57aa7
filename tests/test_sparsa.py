"""SpaRSA against scikit-learn's Lasso, exact sparse recovery, matrix vs normal-equation inputs."""

import json

import numpy as np
import pytest
from sklearn.linear_model import Lasso

from reconstruct.sparsa import HISTORY_POINTS, OBJECTIVE_WINDOW, Gram, parse_lambda, sparsa
from rig.errors import ConfigError


def problem(seed, n=150, J=60, k=6, noise=0.05, spread=30.0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, J)) * np.geomspace(1 / spread, spread, J)  # badly scaled columns
    x = np.zeros(J)
    x[rng.choice(J, k, replace=False)] = rng.normal(size=k)
    return A, A @ x + noise * rng.normal(size=n)


def smooth_problem(seed, n=300, J=120):
    """Strongly correlated smooth columns (like a BRDF basis): the duality gap closes slowly."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    A = np.cos(np.outer(t, np.arange(J)) * np.pi / 2) + 0.01 * rng.normal(size=(n, J))
    x = np.zeros(J)
    x[rng.choice(J, 10, replace=False)] = rng.normal(size=10)
    return A, A @ x + 0.01 * rng.normal(size=n)


def objective(A, b, lam, x):
    return 0.5 * np.sum((A @ x - b) ** 2) + lam * np.sum(np.abs(x))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("fraction", [0.3, 0.03, 0.003])
def test_same_objective_as_sklearn_lasso(seed, fraction):
    A, b = problem(seed)
    lam = fraction * np.max(np.abs(A.T @ b))
    res = sparsa(A, b, lam=lam, tol=1e-10)
    ref = Lasso(alpha=lam / len(b), fit_intercept=False, tol=1e-14, max_iter=200_000).fit(A, b)
    f_ref = objective(A, b, lam, ref.coef_)
    assert abs(objective(A, b, lam, res.x) - f_ref) <= 1e-6 * f_ref
    assert res.final_objective == pytest.approx(objective(A, b, lam, res.x), rel=1e-12)
    assert res.stop_reason in ("gap", "objective")


def test_exact_recovery_of_a_sparse_vector():
    rng = np.random.default_rng(4)
    n, J, k = 80, 256, 8
    A = rng.normal(size=(n, J)) / np.sqrt(n)
    x = np.zeros(J)
    support = rng.choice(J, k, replace=False)
    x[support] = rng.choice([-1, 1], k) * rng.uniform(1, 2, k)
    res = sparsa(A, A @ x, lam=1e-5, tol=1e-9, debias=True)
    np.testing.assert_allclose(res.x, x, atol=1e-6)
    assert set(np.flatnonzero(np.abs(res.x) > 1e-6)) == set(support)


def test_matrix_and_gram_inputs_agree():
    A, b = problem(5)
    lam = 0.01 * np.max(np.abs(A.T @ b))
    a = sparsa(A, b, lam=lam, tol=1e-9)
    g = sparsa(gram=Gram.from_matrix(A, b), lam=lam, tol=1e-9)
    np.testing.assert_allclose(g.x, a.x, atol=1e-8 * np.abs(a.x).max())
    assert g.final_objective == pytest.approx(a.final_objective, rel=1e-10)
    assert g.lam_max == pytest.approx(a.lam_max, rel=1e-12)
    # normal equations accumulated from two halves of the rows give the same problem
    half = Gram.from_matrix(A[:70], b[:70]) + Gram.from_matrix(A[70:], b[70:])
    h = sparsa(gram=half, lam=lam, tol=1e-9)
    np.testing.assert_allclose(h.x, a.x, atol=1e-8 * np.abs(a.x).max())


def test_lambda_max_gives_zero_and_fraction_forms_agree():
    A, b = problem(6)
    lam_max = np.max(np.abs(A.T @ b))
    zero = sparsa(A, b, lam=1.01 * lam_max)
    assert zero.stop_reason == "zero" and not np.any(zero.x)
    assert zero.lam_max == pytest.approx(lam_max)
    just_below = sparsa(A, b, lam=0.99 * lam_max, tol=1e-8)
    assert 1 <= np.count_nonzero(just_below.x) <= 2
    s = sparsa(A, b, lam="0.05max", tol=1e-9)
    f = sparsa(A, b, lambda_fraction=0.05, tol=1e-9)
    a = sparsa(A, b, lam=0.05 * lam_max, tol=1e-9)
    np.testing.assert_allclose(s.x, a.x)
    np.testing.assert_allclose(f.x, a.x)


def test_weighted_penalty_matches_rescaled_lasso():
    # lam sum w_j |x_j| with x_j = y_j / w_j is the plain lasso in y on columns A_j / w_j
    A, b = problem(7, J=30)
    w = np.linspace(1, 4, 30)
    lam = 0.02 * np.max(np.abs(A.T @ b))
    res = sparsa(A, b, lam=lam, weights=w, tol=1e-10)
    plain = sparsa(A / w, b, lam=lam, tol=1e-10)
    np.testing.assert_allclose(res.x, plain.x / w, atol=1e-7 * np.abs(res.x).max())


def test_history_and_gap_decrease_to_tolerance():
    A, b = problem(8)
    res = sparsa(A, b, lam="0.01max", tol=1e-6)
    assert len(res.objective) == len(res.gap) == len(res.nnz) > 1
    assert res.stop_reason == "gap" and res.final_gap <= 1e-6
    assert res.objective[-1] <= res.objective[0]
    s = res.summary()
    assert s["nnz"] == np.count_nonzero(res.x) and s["stop_reason"] == "gap"


def test_without_continuation_or_scaling_reaches_the_same_point():
    A, b = problem(9)
    lam = 0.02 * np.max(np.abs(A.T @ b))
    ref = sparsa(A, b, lam=lam, tol=1e-10)
    for kw in ({"continuation": False}, {"scale_columns": False}):
        other = sparsa(A, b, lam=lam, tol=1e-10, max_iter=200_000, **kw)
        assert other.final_objective == pytest.approx(ref.final_objective, rel=1e-7)


def test_debiasing_is_least_squares_on_the_support():
    A, b = problem(10)
    res = sparsa(A, b, lam="0.05max", tol=1e-9, debias=True)
    s = np.flatnonzero(res.x)
    ls, *_ = np.linalg.lstsq(A[:, s], b, rcond=None)
    np.testing.assert_allclose(res.x[s], ls, rtol=1e-6)
    assert res.debiased


def test_bad_arguments():
    A, b = problem(11, n=10, J=5, k=2)
    with pytest.raises(ConfigError, match=r"'0\.01max'"):
        sparsa(A, b, lam="lots")
    with pytest.raises(ConfigError, match="fit layer"):
        sparsa(A, b, lam="auto")
    with pytest.raises(ConfigError, match="either A and b, or gram"):
        sparsa(A, None, lam=1.0)
    with pytest.raises(ConfigError, match="weights"):
        sparsa(A, b, lam=1.0, weights=-np.ones(5))
    assert parse_lambda("0.5max") == ("fraction", 0.5)
    assert parse_lambda(2) == ("abs", 2.0)


def test_history_is_every_iterate_measured_at_the_final_lambda():
    # sparsa is deterministic, so a run stopped by max_iter=k ends at the k-th iterate of the
    # full run: the full run's history entry k must be that iterate's objective and non-zeros
    A, b = problem(12)
    lam = 0.003 * np.max(np.abs(A.T @ b))
    full = sparsa(A, b, lam=lam, tol=1e-10)
    n = full.iterations
    assert n > 5 and len(full.objective) == len(full.gap) == len(full.nnz) == n
    np.testing.assert_array_equal(full.iteration, np.arange(1, n + 1))
    for k in sorted({1, 2, 3, n // 3, n // 2, n - 1}):  # early ones are in continuation stages
        part = sparsa(A, b, lam=lam, tol=1e-10, max_iter=k)
        assert part.iterations == k and part.stop_reason == "max_iter"
        assert full.objective[k - 1] == pytest.approx(objective(A, b, lam, part.x), rel=1e-12)
        assert full.nnz[k - 1] == np.count_nonzero(part.x)
        assert 0 <= full.gap[k - 1] <= 1


def test_summary_history_is_downsampled_plain_json():
    A, b = smooth_problem(0)
    long = sparsa(A, b, lam="1e-4max", tol=1e-12)
    assert long.iterations > 3 * HISTORY_POINTS  # so that downsampling happens
    A, b = problem(13)
    for res in (long, sparsa(A, b, lam="0.01max", tol=1e-6)):
        h = res.summary()["history"]
        assert set(h) == {"iteration", "objective", "gap", "nnz"}
        n = min(res.iterations, HISTORY_POINTS)
        assert all(len(v) == n for v in h.values())
        assert h["iteration"][0] == 1 and h["iteration"][-1] == res.iterations
        assert h["iteration"] == sorted(set(h["iteration"]))
        k = np.asarray(h["iteration"]) - 1
        assert h["objective"] == res.objective[k].tolist() and h["gap"] == res.gap[k].tolist()
        assert h["nnz"] == res.nnz[k].tolist()
        assert all(type(v) is int for v in h["iteration"] + h["nnz"])
        assert all(type(v) is float for v in h["objective"] + h["gap"])
        assert json.loads(json.dumps(h)) == h
    # evenly spaced: no gap between kept iterations wider than the ideal spacing rounded up
    steps = np.diff(long.summary()["history"]["iteration"])
    assert steps.max() <= np.ceil((long.iterations - 1) / (HISTORY_POINTS - 1))
    zero = sparsa(A, b, lam=2 * np.max(np.abs(A.T @ b)))
    assert zero.summary()["history"] == {
        "iteration": [0], "objective": [0.5 * float(b @ b)], "gap": [0.0], "nnz": [0],
    }  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("continuation", [False, True])
def test_relative_objective_stop(seed, continuation):
    A, b = smooth_problem(seed)
    lam = 1e-4 * np.max(np.abs(A.T @ b))
    ref = Lasso(alpha=lam / len(b), fit_intercept=False, tol=1e-14, max_iter=500_000).fit(A, b)
    f_ref = objective(A, b, lam, ref.coef_)
    kw = {"lam": lam, "tol": 1e-12, "continuation": continuation, "max_iter": 100_000}
    tight = sparsa(A, b, **kw)
    res = sparsa(A, b, tol_objective=1e-9, **kw)
    loose = sparsa(A, b, tol_objective=1e-6, **kw)
    assert res.stop_reason == loose.stop_reason == "objective"
    # the gap alone would not have stopped it yet, and the objective is within 1e-6 anyway
    assert res.final_gap > 1e-6
    assert abs(res.final_objective - f_ref) <= 1e-6 * f_ref
    assert abs(tight.final_objective - f_ref) <= 1e-10 * f_ref
    # the rule: the best objective fell by <= tol_objective (relative) over the last window
    w = OBJECTIVE_WINDOW
    for r, t in ((res, 1e-9), (loose, 1e-6)):
        best = np.minimum.accumulate(r.objective)
        assert best[-w - 1] - best[-1] <= t * best[-1]
    # a looser tolerance stops no closer to the optimum
    assert loose.final_objective >= res.final_objective - 1e-12 * f_ref
    if not continuation:  # one stage: only the final rule acts, so it can only stop sooner
        assert loose.iterations <= res.iterations < tight.iterations
    with pytest.raises(ConfigError, match="tol_objective"):
        sparsa(A, b, lam=lam, tol_objective=0.0)
