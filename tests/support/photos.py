"""Shared pieces of the photometric-stereo tests (tests/test_photos.py, tests/test_refine.py)."""

from __future__ import annotations

import numpy as np

from reconstruct.bases import make_basis
from sim.imageset import encode

#: a small homogeneous basis: the spatially varying fits of the tests stay quick
SMALL = make_basis("halfdiff", n_theta_h=6, n_theta_d=2, n_phi_d=1)


def dome(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) random distant-light directions 35-80 deg above the object's horizon."""
    rng = np.random.default_rng(seed)
    el = rng.uniform(np.radians(35), np.radians(80), n)
    az = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def measured_samples(s, encoding: str) -> tuple[np.ndarray, np.ndarray]:
    """(K, P, 3) decoded object samples of a simulated set ``s`` (`sim.imageset.render_set`)
    written as ``encoding`` ("linear8" / "linear16"), and their (K, P) validity as an import
    marks it: not clipped, and not below 5% of the pixel's third-brightest unclipped sample."""
    full = 255.0 if encoding == "linear8" else 65535.0
    codes = encode(s.images, encoding)
    I = (codes / full)[:, s.mask]
    clipped = np.any(codes[:, s.mask] >= 0.99 * full, axis=2)
    grey = I.mean(axis=2)
    ref = np.sort(np.where(clipped, -np.inf, grey), axis=0)[-3]
    return I, ~clipped & (grey >= 0.05 * ref)
