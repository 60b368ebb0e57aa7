"""RGL ``.bsdf`` tensor files (Dupuy & Jakob 2018, "An adaptive parameterization for efficient
material acquisition and rendering"): the measured material itself for Mitsuba 3's
``measured`` BSDF and pbrt-v4's ``measured`` material, from any rig BRDF.

The writer follows the reference reader, Mitsuba 3's ``src/bsdfs/measured.cpp`` (the RGB
branch: a ``rgb`` field and no ``wavelengths``) with its tensor container
``src/core/tensor.cpp`` (the same layout as Mitsuba's ``python/tensor_io.py``):

- container: ``b"tensor_file\\0"``, version bytes (1, 0), uint32 field count; per field a
  uint16 name length, the name, uint16 ndim, uint8 dtype (Mitsuba's Struct::Type: 1 uint8,
  10 float32), uint64 byte offset, ndim x uint64 shape; data little-endian, C order, each
  field at an 8-byte aligned offset after the header.
- fields: ``description`` (uint8 text), ``jacobian`` (uint8 [1]), ``theta_i`` and ``phi_i``
  (float32, radians: the incident directions of the slices), ``ndf`` (float32 [n_phi_m,
  n_theta_m]), ``sigma`` (float32 [n_phi_i, n_theta_i]), ``vndf`` and ``luminance`` (float32
  [phi_i, theta_i, n, n]) and ``rgb`` (float32 [phi_i, theta_i, 3, n, n]).
- the reader's coordinates: u(theta) = sqrt(theta / (pi/2)), u(phi) = (phi + pi) / (2 pi); a
  2D table of size (ny, nx) is a bilinear interpolant with vertices at (i / (ny-1),
  j / (nx-1)) (Mitsuba's continuous ``Marginal2D``); tables with parameters are interpolated
  linearly between the slices of theta_i and phi_i. Isotropic: phi_i has 2 entries
  (-pi, pi; the slices equal) and the microfacet azimuth is taken relative to phi_i.
- evaluation (the reader): m = normalize(wi + wo), u_m = (u(theta_m), u(phi_m - phi_i)),
  sample = vndf^-1(u_m), value = rgb(sample) [x ndf(u_m) / (4 sigma(u(theta_i)))
  when ``jacobian`` is 1] = rho(wi, wo) cos(theta_o).
- sampling (the reader): sample -> luminance warp -> vndf warp -> u_m -> m -> wo = reflect,
  pdf = pdf_lum pdf_vndf / (max(2 pi^2 u_m.x sin(theta_m), 1e-6) 4 (wi . m)).

What rig writes (stated, not the paper's acquisition): the NDF is a fitted microfacet
distribution, GGX with the alpha given (`rig brdf export` takes the principled projection's
specular_roughness^2), D(m) = alpha^2 / (pi cos^4 (alpha^2 + tan^2)^2) on the ``ndf`` grid;
sigma(wi) = integral of D(m) max(0, wi . m) dm = cos(theta_i) (1 + Lambda(wi)) of the same
GGX (Smith, closed form). The VNDF warp is the identity (a constant ``vndf`` table, which the
continuous Marginal2D normalises to density 1), so the rgb grid lies directly in (u(theta_m),
u(phi_m - phi_i)), the square-root warp putting vertices at the specular peak; the paper's
adaptive VNDF parameterisation (denser vertices where the measured VNDF is) is not used.
``jacobian`` is 1: rgb holds rho cos(theta_o) 4 sigma / D at each vertex, which the reader
multiplies back by D / (4 sigma) (a smooth quantity to interpolate under a lobe). The
luminance table is Y(rho cos(theta_o)) (Rec.709 weights) times the reader's Jacobian from u_m
to wo, so wo is importance-sampled close to rho cos; a floor of `LUMINANCE_FLOOR` of the
slice mean keeps every direction above the horizon sampled. Colours are linear sRGB (the RGB
variants' space); a BRDF in another space is converted first (`FittedBRDF.in_space`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.session import write_atomic
from rig.errors import ConfigError, FormatError

#: Mitsuba Struct::Type codes of the dtypes written
DTYPES = {np.dtype(np.uint8): 1, np.dtype(np.float32): 10}
#: vertices per side of the rgb / luminance grid, incident elevations (theta_i slices)
RESOLUTION = 64
N_THETA_I = 24
#: luminance floor, as a fraction of each slice's mean over vertices above the horizon
LUMINANCE_FLOOR = 1e-3
#: Rec.709 luminance weights (linear sRGB)
LUMA = np.array([0.2126, 0.7152, 0.0722])
#: largest elevation at which a slice is evaluated (the last slice lies at 90 deg)
THETA_I_EVAL_MAX = np.radians(89.5)


def u_to_theta(u):
    return np.square(u) * (np.pi / 2)


def ggx_ndf(alpha: float, cos_m) -> np.ndarray:
    """GGX D(m) (1/sr) at cos(theta_m), projected-area normalised (integral D cos = 1)."""
    c2 = np.square(np.clip(cos_m, 0.0, 1.0))
    a2 = alpha * alpha
    return a2 / (np.pi * np.square(c2 * (a2 - 1.0) + 1.0))


def ggx_sigma(alpha: float, cos_i) -> np.ndarray:
    """Projected area sigma(wi) = integral D(m) max(0, wi . m) dm = cos_i (1 + Lambda(wi))."""
    c = np.clip(cos_i, 0.0, 1.0)
    t2 = (1.0 - c * c) / np.maximum(c * c, 1e-12)
    lam = 0.5 * (np.sqrt(1.0 + alpha * alpha * t2) - 1.0)
    return np.where(c > 1e-6, c * (1.0 + lam), 0.5 * alpha * np.sqrt(1.0 - c * c))


@dataclass(frozen=True)
class RglTables:
    """The fields of a ``.bsdf`` file (module docstring), float32 except the text and flag."""

    fields: dict
    alpha: float

    @property
    def resolution(self) -> int:
        return int(self.fields["rgb"].shape[-1])


def rgl_tables(
    brdf, alpha: float, *, resolution: int = RESOLUTION, n_theta_i: int = N_THETA_I,
    description: str = "rig BRDF",
) -> RglTables:  # fmt: skip
    """The ``.bsdf`` fields of ``brdf`` (anything with ``eval(wi, wo)`` -> rho (..., 3) in
    1/sr, linear sRGB) with the GGX NDF of ``alpha`` (module docstring)."""
    if not (np.isfinite(alpha) and 1e-4 <= alpha <= 1.0):
        raise ConfigError(f"rgl export: alpha={alpha!r} is not allowed; expected in [1e-4, 1]")
    if resolution < 4 or n_theta_i < 3:
        raise ConfigError(
            f"rgl export: resolution {resolution} x {n_theta_i} is not allowed; expected at "
            "least 4 vertices per side and 3 incident elevations"
        )
    n = int(resolution)
    grid = np.linspace(0.0, 1.0, n)
    # theta_i slices at the sigma grid's vertices: u(theta_i) = t / (n_theta_i - 1)
    u_i = np.linspace(0.0, 1.0, n_theta_i)
    theta_i = u_to_theta(u_i)
    theta_m = u_to_theta(grid)
    dphi = (2.0 * grid - 1.0) * np.pi
    ndf_row = ggx_ndf(alpha, np.cos(theta_m))
    sigma_row = ggx_sigma(alpha, np.cos(theta_i))
    TM, DP = np.meshgrid(theta_m, dphi, indexing="xy")  # [y = phi, x = theta]
    rgb = np.zeros((n_theta_i, 3, n, n))
    lum = np.zeros((n_theta_i, n, n))
    for t, th in enumerate(theta_i):
        th_eval = min(th, THETA_I_EVAL_MAX)
        wi = np.array([np.sin(th_eval), 0.0, np.cos(th_eval)])  # phi_i = 0 (isotropy)
        m = np.stack([np.cos(DP) * np.sin(TM), np.sin(DP) * np.sin(TM), np.cos(TM)], -1)
        dot = m @ wi
        wo = 2.0 * dot[..., None] * m - wi
        ok = (dot > 0) & (wo[..., 2] > 1e-9)
        wo_safe = np.where(ok[..., None], wo, [0.0, 0.0, 1.0])
        rho = np.asarray(brdf.eval(np.broadcast_to(wi, wo.shape), wo_safe), dtype=float)
        if rho.shape != (n, n, 3) or not np.all(np.isfinite(rho)):
            raise FormatError("rgl export: the BRDF gave non-finite or non-RGB values")
        value = np.where(ok[..., None], rho * wo_safe[..., 2:], 0.0)  # rho cos(theta_o)
        scale = 4.0 * sigma_row[t] / ndf_row[None, :]
        rgb[t] = np.moveaxis(value * scale[..., None], -1, 0)
        jac = np.maximum(2.0 * np.pi**2 * grid[None, :] * np.sin(TM), 1e-6) * 4.0 * dot
        y = np.where(ok, (value @ LUMA) * jac, 0.0)
        above = ok & (y >= 0)
        mean = float(y[above].mean()) if above.any() else 0.0
        floor = LUMINANCE_FLOOR * mean if mean > 0 else 1.0
        lum[t] = np.where(ok, np.maximum(y, floor), 0.0)
        if not lum[t].any():  # a slice with no direction above the horizon (grazing)
            lum[t] = 1.0
    phi_i = np.array([-np.pi, np.pi])

    def two(a):  # the isotropic pair of identical phi_i slices
        return np.stack([a, a]).astype(np.float32)

    fields = {
        "description": np.frombuffer(description.encode("utf-8"), dtype=np.uint8),
        "jacobian": np.array([1], dtype=np.uint8),
        "theta_i": theta_i.astype(np.float32),
        "phi_i": phi_i.astype(np.float32),
        "ndf": two(ndf_row),
        "sigma": two(sigma_row),
        "vndf": np.ones((2, n_theta_i, 2, 2), dtype=np.float32),
        "luminance": two(lum),
        "rgb": two(rgb),
    }
    return RglTables(fields, float(alpha))


def rgl_for(brdf, material, *, description: str = "", **kwargs) -> RglTables:
    """`rgl_tables` of any rig BRDF (a `FittedBRDF` converted exactly to linear sRGB first)
    with the NDF of its principled projection ``material``: GGX alpha = specular_roughness^2."""
    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    alpha = max(float(material.specular_roughness) ** 2, 1e-4)
    text = description or f"rig BRDF (NDF: GGX alpha {alpha:.4g} from its principled projection)"
    return rgl_tables(brdf, alpha, description=text, **kwargs)


def tensor_bytes(fields: dict) -> bytes:
    """The tensor-file container (module docstring) holding ``fields`` {name: array}."""
    arrays = {k: np.ascontiguousarray(v) for k, v in fields.items()}
    for k, v in arrays.items():
        if v.dtype not in DTYPES:
            raise FormatError(
                f"rgl export: field {k!r} has dtype {v.dtype}; allowed uint8, float32"
            )
    header = bytearray(b"tensor_file\0" + struct.pack("<BBI", 1, 0, len(arrays)))
    entry_sizes = [2 + len(k.encode()) + 2 + 1 + 8 + 8 * v.ndim for k, v in arrays.items()]
    offset = len(header) + sum(entry_sizes)
    blobs = []
    for k, v in arrays.items():
        offset = (offset + 7) // 8 * 8
        name = k.encode("utf-8")
        header += struct.pack("<H", len(name)) + name
        header += struct.pack("<HBQ", v.ndim, DTYPES[v.dtype], offset)
        header += struct.pack("<" + "Q" * v.ndim, *v.shape)
        blobs.append((offset, v.astype(v.dtype.newbyteorder("<")).tobytes()))
        offset += len(blobs[-1][1])
    out = bytearray(header)
    for off, blob in blobs:
        out += b"\0" * (off - len(out)) + blob
    return bytes(out)


def write_rgl(path: str | Path, tables: RglTables) -> Path:
    """Write the ``.bsdf`` file atomically (temporary name, rename)."""
    path = Path(path)
    if path.suffix != ".bsdf":
        raise ConfigError(f"export: {path} has suffix {path.suffix!r}; format rgl writes .bsdf")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, tensor_bytes(tables.fields))
    return path


def mitsuba_measured_snippet(bsdf_file: str, name: str) -> str:
    """A Mitsuba 3 ``measured`` BSDF element reading ``bsdf_file``."""
    return (
        f'<bsdf type="measured" id="{name}_measured">\n'
        f'    <string name="filename" value="{bsdf_file}"/>\n'
        "</bsdf>\n"
    )


def pbrt_measured_lines(bsdf_file: str, name: str) -> list[str]:
    """pbrt-v4 lines of a named ``measured`` material reading ``bsdf_file``."""
    return [
        f'MakeNamedMaterial "{name}_measured"',
        '    "string type" [ "measured" ]',
        f'    "string filename" [ "{bsdf_file}" ]',
    ]


__all__ = [
    "LUMINANCE_FLOOR",
    "N_THETA_I",
    "RESOLUTION",
    "RglTables",
    "ggx_ndf",
    "ggx_sigma",
    "mitsuba_measured_snippet",
    "pbrt_measured_lines",
    "rgl_for",
    "rgl_tables",
    "tensor_bytes",
    "write_rgl",
]
