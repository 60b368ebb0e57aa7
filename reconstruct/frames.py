"""Local shading frames and BRDF angle parametrisations (pure numpy, radians).

Every direction is a unit vector pointing *away* from the surface (toward the light for w_i,
toward the camera for w_o). In a local frame z is the normal. Isotropic BRDFs are written either
as (theta_i, theta_o, phi_d) with phi_d = phi_o - phi_i, or in Rusinkiewicz half/difference
angles (theta_h, theta_d, phi_d). All functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np


def normalize(v: np.ndarray, axis: int = -1) -> np.ndarray:
    """Unit vectors along ``axis`` (zero vectors stay zero)."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def tangent_frame(n: np.ndarray) -> np.ndarray:
    """Orthonormal right-handed frames (..., 3, 3) whose rows are (t, b, n) for unit normals n.

    Branchless construction of Duff et al. (JCGT 2017); continuous except across n_z = 0-.
    ``frame @ w`` takes a world vector to local coordinates.
    """
    n = np.asarray(n, dtype=float)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    bt = np.stack([b, sign + y * y * a, -y], axis=-1)
    return np.stack([t, bt, n], axis=-2)


def to_local(frame: np.ndarray, w: np.ndarray) -> np.ndarray:
    """World directions w (..., 3) into the local frames (..., 3, 3) from `tangent_frame`."""
    return np.einsum("...ij,...j->...i", frame, w)


def spherical(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta, phi) of local unit vectors: theta from +z in [0, pi], phi = atan2(y, x)."""
    w = np.asarray(w, dtype=float)
    theta = np.arccos(np.clip(w[..., 2], -1.0, 1.0))
    phi = np.arctan2(w[..., 1], w[..., 0])
    return theta, phi


def from_spherical(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Local unit vectors from (theta, phi)."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def io_angles(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_i, theta_o, phi_d) of local directions; phi_d = phi_o - phi_i wrapped to (-pi, pi]."""
    ti, pi_ = spherical(wi)
    to, po = spherical(wo)
    pd = np.angle(np.exp(1j * (po - pi_)))
    return ti, to, pd


def half_diff(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rusinkiewicz (theta_h, theta_d, phi_d) of local directions (phi_d in (-pi, pi]).

    h = normalize(wi + wo); d is wi expressed in the frame where h is the pole, i.e. wi rotated
    by -phi_h about z and then by -theta_h about y.
    """
    wi = np.asarray(wi, dtype=float)
    wo = np.asarray(wo, dtype=float)
    h = normalize(wi + wo)
    th, ph = spherical(h)
    c, s = np.cos(-ph), np.sin(-ph)
    x1 = c * wi[..., 0] - s * wi[..., 1]
    y1 = s * wi[..., 0] + c * wi[..., 1]
    z1 = wi[..., 2]
    c, s = np.cos(-th), np.sin(-th)
    x2 = c * x1 + s * z1
    z2 = -s * x1 + c * z1
    td = np.arccos(np.clip(z2, -1.0, 1.0))
    pd = np.arctan2(y1, x2)
    return th, td, pd


def half_diff_to_io(theta_h, theta_d, phi_d, phi_h=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `half_diff`: local (wi, wo) from (theta_h, theta_d, phi_d[, phi_h])."""
    theta_h, theta_d, phi_d, phi_h = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (theta_h, theta_d, phi_d, phi_h))
    )
    d = from_spherical(theta_d, phi_d)
    h = from_spherical(theta_h, phi_h)

    def rot(v, th, ph):
        c, s = np.cos(th), np.sin(th)
        x = c * v[..., 0] + s * v[..., 2]
        z = -s * v[..., 0] + c * v[..., 2]
        y = v[..., 1]
        c, s = np.cos(ph), np.sin(ph)
        return np.stack([c * x - s * y, s * x + c * y, z], axis=-1)

    wi = rot(d, theta_h, phi_h)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return wi, wo


__all__ = [
    "from_spherical",
    "half_diff",
    "half_diff_to_io",
    "io_angles",
    "normalize",
    "spherical",
    "tangent_frame",
    "to_local",
]
