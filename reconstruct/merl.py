"""MERL `.binary` tabulated isotropic BRDFs (Matusik et al. 2003), bit-compatible with the
reference reader ``BRDFRead.cpp`` (layout in NOTES.md).

File layout: a header of three little-endian int32 (90, 90, 180) = (theta_h, theta_d, phi_d)
bins, then 3 x 1,458,000 float64, all red, then all green, then all blue, at flat index
``i_phid + 180 (i_thetad + 90 i_thetah)``. Values are in file units; multiplied by the channel
scales (1/1500, 1.15/1500, 1.66/1500) they are rho in 1/sr. A negative value means no data.

Bin lookup (the reference's): ``i_thetah = floor(sqrt(theta_h / (pi/2)) 90)``,
``i_thetad = floor(theta_d / (pi/2) 90)``, ``i_phid = floor(phi_d / pi 180)`` after folding
phi_d into [0, pi) (add pi when negative: reciprocity), each clipped to its range.

Bin centres (this module's convention, used by `tabulate_merl`): the centre of each bin in the
index space of the lookup, so a centre always looks itself up:
``theta_h = ((i + 0.5) / 90)^2 pi/2``, ``theta_d = (j + 0.5) / 90 pi/2``,
``phi_d = (k + 0.5) / 180 pi``. (Other readers use i/90 or i/89; only round trips are exact.)

Evaluation (`MerlBRDF.eval`, ``interpolation=``): ``"trilinear"`` (the default) interpolates
between the 8 bin centres around a direction pair in the table's own index space, where the
centres sit at integers: ``u_h = sqrt(theta_h / (pi/2)) 90 - 0.5`` (the square-root warp),
``u_d = theta_d / (pi/2) 90 - 0.5``, ``u_p = phi_d / pi 180 - 0.5``; u_h and u_d are clamped
to [0, 89] (constant beyond the first and last centres), u_p wraps modulo 180 (rho has period
pi in phi_d by reciprocity, so bin 179 neighbours bin 0). Corners without data get no weight
and the others are renormalised; no valid corner gives 0. At a bin centre it returns the bin's
value. ``"nearest"`` is the reference's lookup, bit-exact with ``lookup_brdf_val``. A table of
a smooth BRDF reads within 1% of its source (rho cos) for theta_i < 80 deg with trilinear,
2.9% with nearest (tests/test_merl.py, docs/benchmarks.md issue 27).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from reconstruct.atomic import write_atomically
from reconstruct.brdf import BRDF
from reconstruct.frames import half_diff, half_diff_to_io
from rig.errors import FormatError, InputError

N_THETA_H, N_THETA_D, N_PHI_D = 90, 90, 180
SHAPE = (N_THETA_H, N_THETA_D, N_PHI_D)
N_BINS = N_THETA_H * N_THETA_D * N_PHI_D  # 1,458,000
#: multiply file values by these to get rho in 1/sr (red, green, blue)
SCALES = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
HEADER_BYTES = 12
FILE_BYTES = HEADER_BYTES + 3 * N_BINS * 8
#: the value `tabulate_merl` writes where a bin centre has no valid configuration
NO_DATA = -1.0
#: `MerlBRDF` evaluation methods (module docstring); the first is the default
INTERPOLATIONS = ("trilinear", "nearest")


def bin_indices(
    theta_h: np.ndarray, theta_d: np.ndarray, phi_d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference bin indices (i_thetah, i_thetad, i_phid) of half/difference angles (radians)."""
    th = np.asarray(theta_h, dtype=float)
    td = np.asarray(theta_d, dtype=float)
    pd = np.asarray(phi_d, dtype=float)
    ih = np.floor(np.sqrt(np.clip(th, 0.0, None) / (np.pi / 2)) * N_THETA_H)
    ih = np.where(th <= 0.0, 0, ih)
    idd = np.floor(td / (np.pi / 2) * N_THETA_D)
    pd = np.where(pd < 0.0, pd + np.pi, pd)
    ip = np.floor(pd / np.pi * N_PHI_D)
    return (
        np.clip(ih, 0, N_THETA_H - 1).astype(np.intp),
        np.clip(idd, 0, N_THETA_D - 1).astype(np.intp),
        np.clip(ip, 0, N_PHI_D - 1).astype(np.intp),
    )


def bin_centres() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_h, theta_d, phi_d) of every bin centre, each (90, 90, 180), radians (see module)."""
    ih = (np.arange(N_THETA_H) + 0.5) / N_THETA_H
    th = ih * ih * (np.pi / 2)
    td = (np.arange(N_THETA_D) + 0.5) / N_THETA_D * (np.pi / 2)
    pd = (np.arange(N_PHI_D) + 0.5) / N_PHI_D * np.pi
    return np.meshgrid(th, td, pd, indexing="ij")


def bin_coordinates(
    theta_h: np.ndarray, theta_d: np.ndarray, phi_d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous index coordinates (u_h, u_d, u_p) of half/difference angles (radians), bin
    centres at integers (module docstring); phi_d folded into [0, pi), nothing clamped."""
    th = np.clip(np.asarray(theta_h, dtype=float), 0.0, None)
    pd = np.asarray(phi_d, dtype=float)
    pd = np.where(pd < 0.0, pd + np.pi, pd)
    return (
        np.sqrt(th / (np.pi / 2)) * N_THETA_H - 0.5,
        np.asarray(theta_d, dtype=float) / (np.pi / 2) * N_THETA_D - 0.5,
        pd / np.pi * N_PHI_D - 0.5,
    )


def _clamped_pair(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower and upper neighbour indices and the upper's weight, constant outside [0, n-1]."""
    u = np.clip(u, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(u), n - 2).astype(np.intp)
    return i0, i0 + 1, u - i0


def trilinear_corners(
    theta_h: np.ndarray, theta_d: np.ndarray, phi_d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Flat bin indices (..., 8) and trilinear weights (..., 8) of the 8 bin centres around
    each (theta_h, theta_d, phi_d) in index space (module docstring); weights sum to 1."""
    uh, ud, up = bin_coordinates(theta_h, theta_d, phi_d)
    h0, h1, fh = _clamped_pair(uh, N_THETA_H)
    d0, d1, fd = _clamped_pair(ud, N_THETA_D)
    fl = np.floor(up)
    fp = up - fl
    p0 = fl.astype(np.intp) % N_PHI_D
    p1 = (p0 + 1) % N_PHI_D
    idx, wts = [], []
    for ih, wh in ((h0, 1.0 - fh), (h1, fh)):
        for idd, wd in ((d0, 1.0 - fd), (d1, fd)):
            for ip, wp in ((p0, 1.0 - fp), (p1, fp)):
                idx.append(ip + N_PHI_D * (idd + N_THETA_D * ih))
                wts.append(wh * wd * wp)
    return np.stack(idx, axis=-1), np.stack(wts, axis=-1)


@dataclass(frozen=True, eq=False)
class MerlBRDF:
    """A tabulated MERL BRDF. ``table`` (3, 90, 90, 180) float64 in the FILE's units (multiply
    by `SCALES` for 1/sr); negative entries mean no data (a bin with a negative value in any
    channel). ``eval`` returns rho (..., 3) in 1/sr, 0 below the horizon, interpolated
    (``interpolation="trilinear"``, the default) or the reference ``lookup_brdf_val``'s nearest
    bin (``"nearest"``, 0 in bins without data); module docstring."""

    table: np.ndarray
    interpolation: str = INTERPOLATIONS[0]

    def __post_init__(self):
        if self.interpolation not in INTERPOLATIONS:
            raise InputError(
                f"MERL table: interpolation {self.interpolation!r} is not known; valid: "
                f"{', '.join(INTERPOLATIONS)}"
            )
        t = np.asarray(self.table)
        if t.shape != (3, *SHAPE):
            raise FormatError(
                f"MERL table: shape {t.shape} is not allowed; expected (3, 90, 90, 180)"
            )
        t = np.array(t, dtype=np.float64)  # private copy
        t.setflags(write=False)
        object.__setattr__(self, "table", t)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = np.broadcast_arrays(np.asarray(wi, dtype=float), np.asarray(wo, dtype=float))
        th, td, pd = half_diff(wi, wo)
        if self.interpolation == "nearest":
            ih, idd, ip = bin_indices(th, td, pd)
            vals = self._rows[ip + N_PHI_D * (idd + N_THETA_D * ih)]
        else:
            idx, wts = trilinear_corners(th, td, pd)
            wts = wts * self._valid_flat[idx]
            acc = np.einsum("...k,...kc->...c", wts, self._rows[idx])
            total = wts.sum(axis=-1, keepdims=True)
            vals = np.where(total > 0, acc / np.where(total > 0, total, 1.0), 0.0)
        ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        return np.where(ok[..., None], vals, 0.0)

    def with_interpolation(self, interpolation: str) -> MerlBRDF:
        """The same table evaluated with ``interpolation`` (`INTERPOLATIONS`)."""
        return MerlBRDF(self.table, interpolation)

    @cached_property
    def _valid_flat(self) -> np.ndarray:
        return np.ascontiguousarray(self.valid.reshape(-1))

    @cached_property
    def _rows(self) -> np.ndarray:
        """(1,458,000, 3) rho in 1/sr per flat bin index, no-data bins 0: one row per lookup."""
        rows = self.table.reshape(3, -1).T * SCALES
        return np.ascontiguousarray(
            np.where(np.all(self.table >= 0, axis=0).reshape(-1, 1), rows, 0.0)
        )

    #: a table holds one value per unordered (wi, wo) pair (phi_d folded): reciprocal
    reciprocal = True

    @property
    def valid(self) -> np.ndarray:
        """(90, 90, 180) bool: bins with data in all three channels."""
        return np.all(self.table >= 0, axis=0)


def read_merl(path: str | Path, *, interpolation: str = INTERPOLATIONS[0]) -> MerlBRDF:
    """Read a MERL `.binary` file, evaluated with ``interpolation`` (`MerlBRDF`); FormatError
    naming the file if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such MERL .binary file")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES)
        if len(head) < HEADER_BYTES:
            raise FormatError(
                f"{path}: MERL file too short for its header ({size} bytes; expected {FILE_BYTES})"
            )
        dims = tuple(int(x) for x in np.frombuffer(head, dtype="<i4"))
        if dims != SHAPE:
            raise FormatError(
                f"{path}: MERL header dimensions {dims} are not allowed; expected {SHAPE}"
            )
        if size != FILE_BYTES:
            raise FormatError(
                f"{path}: MERL file is {size} bytes; a (90, 90, 180) table is exactly "
                f"{FILE_BYTES} bytes"
            )
        body = np.frombuffer(f.read(), dtype="<f8")
    return MerlBRDF(body.reshape(3, *SHAPE), interpolation)


def merl_bytes(table: np.ndarray) -> bytes:
    """The exact bytes of a `.binary` file holding ``table`` (3, 90, 90, 180) in file units."""
    t = np.asarray(table)
    if t.shape != (3, *SHAPE):
        raise FormatError(f"MERL table: shape {t.shape} is not allowed; expected (3, 90, 90, 180)")
    if not np.all(np.isfinite(t)):
        raise FormatError("MERL table: contains NaN or infinite values")
    return np.asarray(SHAPE, dtype="<i4").tobytes() + np.ascontiguousarray(t, dtype="<f8").tobytes()


def write_merl(path: str | Path, table: np.ndarray | MerlBRDF) -> None:
    """Write a `.binary` file atomically (temporary name in the same folder, then rename).

    ``table`` is a `MerlBRDF` or a (3, 90, 90, 180) array in FILE units (rho / `SCALES`).
    """
    path = Path(path)
    data = merl_bytes(table.table if isinstance(table, MerlBRDF) else table)
    write_atomically(path, lambda f: f.write(data))


def tabulate_merl(brdf: BRDF, *, chunk: int = 1 << 17) -> MerlBRDF:
    """Sample any BRDF at the bin centres (module docstring) into a `MerlBRDF`.

    Each bin centre is turned into local (wi, wo) with phi_h = 0 (isotropy). Bins whose centre
    has wi or wo at or below the horizon get `NO_DATA` (negative), as in measured files. A
    table holds reciprocal BRDFs only (phi_d is folded by reciprocity), so each bin holds the
    reciprocal part (rho(wi, wo) + rho(wo, wi)) / 2: the model's own value when it is
    reciprocal, and the reciprocal BRDF closest to it (least squares) when it is not (e.g. a
    glTF clear coat, whose Fresnel takes n.v).
    """
    th, td, pd = (a.reshape(-1) for a in bin_centres())
    out = np.empty((N_BINS, 3))
    for s in range(0, N_BINS, chunk):
        wi, wo = half_diff_to_io(th[s : s + chunk], td[s : s + chunk], pd[s : s + chunk])
        rho = np.asarray(brdf.eval(wi, wo), dtype=float) + np.asarray(brdf.eval(wo, wi), float)
        rho = 0.5 * rho / SCALES
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        out[s : s + chunk] = np.where(ok[:, None], rho, NO_DATA)
    return MerlBRDF(out.T.reshape(3, *SHAPE))


__all__ = [
    "FILE_BYTES",
    "INTERPOLATIONS",
    "NO_DATA",
    "SCALES",
    "MerlBRDF",
    "bin_centres",
    "bin_coordinates",
    "bin_indices",
    "merl_bytes",
    "read_merl",
    "tabulate_merl",
    "trilinear_corners",
    "write_merl",
]
