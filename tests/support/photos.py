"""Shared pieces of the photometric-stereo tests (tests/test_photos.py, tests/test_refine.py)."""

from __future__ import annotations

import numpy as np

from reconstruct.bases import make_basis

#: a small homogeneous basis: the spatially varying fits of the tests stay quick
SMALL = make_basis("halfdiff", n_theta_h=6, n_theta_d=2, n_phi_d=1)


def dome(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) random distant-light directions 35-80 deg above the object's horizon."""
    rng = np.random.default_rng(seed)
    el = rng.uniform(np.radians(35), np.radians(80), n)
    az = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
