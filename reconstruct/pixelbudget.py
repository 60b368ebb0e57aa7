"""How many object pixels the default single-image fit uses (issue 14; pure).

Every object pixel is used when that costs little; otherwise a random subset as large as the
budget allows, with the reason in words. Cost model: the compiled assembly's work is about
pixels x lit lighting terms per pixel x the basis functions one (pixel, term) pair updates per
channel (`pair_work`), and the system matrix A (C x P x J float64) must fit `MATRIX_BUDGET`.
`WORK_BUDGET` is ~10 s of CPU (~5 s wall on 2 cores) of the benchmark machine for the default
basis, whose loop took ~140 ns of CPU per (pixel, term) pair for all three channels
(docs/benchmarks.md, issue 14): a 512 x 512 sphere (205,892 pixels) under the merged sunny map
(~355 lit terms per pixel) fits whole.
"""

from __future__ import annotations

from reconstruct.bases import HalfDiffBasis, HalfDiffThetaDBasis, PaperBasis

WORK_BUDGET = 2.5e9
MATRIX_BUDGET = 512 * 2**20


def pair_work(basis) -> int:
    """Basis values one (pixel, lighting term) pair updates per channel, plus its setup."""
    if hasattr(basis, "pair_work"):
        return int(basis.pair_work())
    if isinstance(basis, (HalfDiffBasis, HalfDiffThetaDBasis)):
        return 2 * basis.n_theta_d * basis.n_phi_d + 1 + 4
    if isinstance(basis, PaperBasis):
        return basis.n_cosines * basis.n_bands + 4
    return 4 * basis.n_functions  # the direct quadrature through eval


def fit_pixels(n_pixels: int, basis, lit_terms: float, channels: int) -> tuple[int | None, str]:
    """(None: all ``n_pixels``, or the subset size; the reason) for a fit with ``basis`` whose
    pixels each see ``lit_terms`` lighting terms above their horizon on average."""
    work = float(n_pixels) * float(lit_terms) * channels * pair_work(basis)
    matrix = 8.0 * channels * n_pixels * basis.n_functions
    if work <= WORK_BUDGET and matrix <= MATRIX_BUDGET:
        return None, f"all {n_pixels} object pixels"
    by_work = int(WORK_BUDGET / max(1.0, lit_terms * channels * pair_work(basis)))
    by_matrix = int(MATRIX_BUDGET / (8.0 * channels * basis.n_functions))
    keep = max(1, min(n_pixels, by_work, by_matrix))
    if by_work <= by_matrix:
        why = (f"{lit_terms:.0f} lit lighting terms per pixel x {n_pixels} pixels is "
               f"{work / WORK_BUDGET:.1f}x the assembly budget")  # fmt: skip
    else:
        why = (f"the system matrix of {n_pixels} pixels x {basis.n_functions} functions would "
               f"take {matrix / 2**20:.0f} MiB (budget {MATRIX_BUDGET / 2**20:.0f} MiB)")  # fmt: skip
    return keep, f"{keep} of {n_pixels} object pixels at random: {why}; --pixels N overrides"


__all__ = ["MATRIX_BUDGET", "WORK_BUDGET", "fit_pixels", "pair_work"]
