"""A realistic simulated photometric-stereo image set in the DiLiGenT layout (`rig sim imageset`).

What a user with an existing set has, with its ground truth: a textured glossy object (an albedo
map and two specular materials mixed by a weight map, rho_p = a_p / pi + sum_k w_pk S_k with the
project's BRDF models, `reconstruct.brdf`) under N distant lights, seen by the default
orthographic camera (DESIGN.md: +Z toward the camera, image row 0 up). Shapes (`SHAPES`):

``sphere``  a sphere filling most of the frame (convex: attached shadows only);
``crater``  a dome with a raised ring on it (a height field, non-convex): the ring casts shadows
            on the dome and into its own inside, found by ray-marching the height field toward
            each light (`cast_shadows`).

The files are what a real set gets wrong: the light directions written are the true ones turned
by 1-2 deg (random axis), the intensities written are ones (or the nominal colour) while the true
ones are off by up to +-20% per light, the exposure saturates the brightest highlights, the
sensor adds shot and read noise, and the images are 8- or 16-bit, linear or sRGB-encoded
(`ENCODINGS`). The truth (normals, albedo, weights, materials, the true lights and the
unclipped linear images' shadow masks) goes to ``truth/``, outside the DiLiGenT files, so an
import computes its own normals as with a real set.

Pure functions (`height_field`, `cast_shadows`, `texture_maps`, `make_lights`, `render_set`,
`encode`) and one writer (`write_imageset`).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.brdf import CookTorrance
from reconstruct.frames import tangent_frame, to_local
from rig.errors import ConfigError, InputError

SHAPES = ("sphere", "crater")
#: encoding name -> (bits, curve)
ENCODINGS = {"linear16": (16, "linear"), "linear8": (8, "linear"), "srgb8": (8, "srgb"),
             "srgb16": (16, "srgb")}  # fmt: skip
INTENSITY_FILES = ("ones", "nominal")
#: the two specular materials (GGX Cook-Torrance, Schlick Fresnel, no diffuse: the albedo map is)
MATERIALS = (
    {"model": "cook_torrance", "specular": (0.6, 0.55, 0.5), "roughness": 0.15},
    {"model": "cook_torrance", "specular": (0.15, 0.15, 0.15), "roughness": 0.4},
)
#: the nominal light colour (light_intensities.txt with --intensities nominal)
NOMINAL_COLOUR = (1.0, 0.96, 0.9)
#: light-direction error written into the file (deg, uniform)
DIRECTION_ERROR_DEG = (1.0, 2.0)
#: relative intensity error (uniform in +-)
INTENSITY_ERROR = 0.2
#: the exposure puts this quantile of the object's values (all frames) at this fraction of full
#: scale: the brightest highlights clip
EXPOSURE_QUANTILE = (0.99, 1.0)
#: sensor noise in full-scale units: shot noise variance X / FULL_WELL, read noise sigma
FULL_WELL = 20000.0
READ_NOISE = 0.0015


@dataclass(frozen=True, eq=False)
class SimImageSet:
    """A rendered set: ``images`` (N, H, W, 3) linear, exposed, noisy, not clipped; ``mask``
    (H, W); ``normals`` (H, W, 3) world; ``albedo`` (H, W, 3); ``weights`` (H, W, K);
    ``materials`` K BRDFs; true ``directions`` (N, 3) and ``intensities`` (N, 3) (relative,
    times the exposure); the ``file_directions`` and ``file_intensities`` the set states;
    ``lit`` (N, H, W) not in cast shadow; ``height`` (H, W) px."""

    images: np.ndarray
    mask: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    weights: np.ndarray
    materials: tuple
    directions: np.ndarray
    intensities: np.ndarray
    file_directions: np.ndarray
    file_intensities: np.ndarray
    lit: np.ndarray
    height: np.ndarray


def _pixel_xy(width: int, height: int):
    """World x (right) and y (up) of pixel centres, in px from the image centre."""
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    return cols - (width - 1) / 2.0, (height - 1) / 2.0 - rows


def height_field(shape: str, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(height (H, W) px, mask (H, W), world normals (H, W, 3)) of ``shape`` (`SHAPES`), from the
    analytic gradient: n = (-dh/dx, -dh/dy, 1) / norm."""
    if shape not in SHAPES:
        raise ConfigError(f"sim imageset: shape {shape!r} is unknown; valid: {', '.join(SHAPES)}")
    x, y = _pixel_xy(width, height)
    R = 0.45 * min(width, height)
    r2 = x * x + y * y
    mask = r2 < (0.985 * R) ** 2
    h = np.sqrt(np.clip(R * R - r2, 1e-9, None))
    hx, hy = -x / h, -y / h
    if shape == "crater":  # a ring (Gaussian cross-section) of height 0.3 R at radius 0.45 R
        r = np.sqrt(r2)
        r0, s, t = 0.45 * R, 0.09 * R, 0.3 * R
        ring = t * np.exp(-((r - r0) ** 2) / (2 * s * s))
        dring = -ring * (r - r0) / (s * s) / np.maximum(r, 1e-9)
        h, hx, hy = h + ring, hx + dring * x, hy + dring * y
    n = np.stack([-hx, -hy, np.ones_like(h)], axis=2)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return np.where(mask, h, 0.0), mask, np.where(mask[..., None], n, 0.0)


def _bilinear(img: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    H, W = img.shape
    c = np.clip(col, 0, W - 1.000001)
    r = np.clip(row, 0, H - 1.000001)
    c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
    fc, fr = c - c0, r - r0
    return ((1 - fr) * ((1 - fc) * img[r0, c0] + fc * img[r0, c0 + 1])
            + fr * ((1 - fc) * img[r0 + 1, c0] + fc * img[r0 + 1, c0 + 1]))  # fmt: skip


def cast_shadows(height: np.ndarray, mask: np.ndarray, directions: np.ndarray,
                 step_px: float = 0.5, bias_px: float = 0.05) -> np.ndarray:  # fmt: skip
    """(N, H, W) bool: the pixel's surface point sees light n (not in a cast shadow), by
    marching from it toward the light over the height field (px, orthographic: world x right,
    y up, z toward the camera) in ``step_px`` steps until the ray is above the highest point.
    Attached shadows (n . l <= 0) are the shading's; this is occlusion only."""
    H, W = height.shape
    rows, cols = np.nonzero(mask)
    h0 = height[rows, cols]
    top = float(height.max())
    out = np.zeros((len(directions), H, W), bool)
    for k, d in enumerate(np.asarray(directions, float)):
        lxy = math.hypot(d[0], d[1])
        lit = np.ones(len(rows), bool)
        if lxy > 1e-6 and d[2] < 1.0:
            rise = d[2] / lxy  # height gained per px travelled in the image plane
            n_steps = math.ceil(min(2 * max(H, W), (top + 1) / max(rise, 1e-6)) / step_px)
            dc, dr = d[0] / lxy, -d[1] / lxy  # image-plane step (row grows downward)
            active = np.ones(len(rows), bool)
            for s in range(1, n_steps + 1):
                t = s * step_px
                idx = np.flatnonzero(active)
                if idx.size == 0:
                    break
                ray = h0[idx] + t * rise
                hf = _bilinear(height, cols[idx] + t * dc, rows[idx] + t * dr)
                hit = hf > ray + bias_px
                lit[idx[hit]] = False
                active[idx[hit | (ray > top)]] = False
        out[k, rows, cols] = lit
    return out


def texture_maps(width: int, height: int, seed: int = 0, n_cells: int = 9):
    """(albedo (H, W, 3), weights (H, W, 2)): Voronoi patches of different albedo with a fine
    stripe texture, and a smooth partition of unity between the glossy and the rough material."""
    rng = np.random.default_rng(seed)
    x, y = _pixel_xy(width, height)
    s = min(width, height)
    centres = rng.uniform(-0.45 * s, 0.45 * s, (n_cells, 2))
    colours = rng.uniform(0.12, 0.75, (n_cells, 3))
    d = (x[..., None] - centres[:, 0]) ** 2 + (y[..., None] - centres[:, 1]) ** 2
    albedo = colours[np.argmin(d, axis=2)]
    stripes = 1.0 + 0.15 * np.sin(2 * np.pi * (x + 0.5 * y) / (0.06 * s))
    albedo = np.clip(albedo * stripes[..., None], 0.02, 0.95)
    field = np.sin(2 * np.pi * x / (0.7 * s) + 0.7) + np.cos(2 * np.pi * y / (0.55 * s) - 0.4)
    w1 = 1.0 / (1.0 + np.exp(-4.0 * field))
    return albedo, np.stack([w1, 1.0 - w1], axis=2)


def make_lights(n: int, seed: int = 0, *, intensity_file: str = "ones"):
    """(true directions (N, 3), true relative intensities (N, 3), file directions, file
    intensities): lights on a spiral over polar angles 12-58 deg from the view axis; the file's
    directions turned by `DIRECTION_ERROR_DEG`, its intensities ``ones`` or the nominal colour,
    the true ones off by up to +-`INTENSITY_ERROR` per light (and +-2% per channel)."""
    if n < 4:
        raise ConfigError(f"sim imageset: {n} lights; at least 4 are needed")
    if intensity_file not in INTENSITY_FILES:
        raise ConfigError(f"sim imageset: intensities {intensity_file!r} is unknown; valid: "
                          f"{', '.join(INTENSITY_FILES)}")  # fmt: skip
    rng = np.random.default_rng(seed + 1)
    k = np.arange(n)
    polar = np.radians(12 + 46 * np.sqrt((k + 0.5) / n))
    az = k * math.pi * (3 - math.sqrt(5)) + 0.3
    true = np.stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)], 1)
    file_dirs = np.empty_like(true)
    for i, d in enumerate(true):
        axis = np.cross(d, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        a = math.radians(rng.uniform(*DIRECTION_ERROR_DEG))
        file_dirs[i] = d * math.cos(a) + np.cross(axis, d) * math.sin(a)  # axis is normal to d
    nominal = np.tile(NOMINAL_COLOUR, (n, 1))
    gain = 1.0 + rng.uniform(-INTENSITY_ERROR, INTENSITY_ERROR, (n, 1))
    true_i = nominal * gain * (1.0 + rng.uniform(-0.02, 0.02, (n, 3)))
    file_i = np.ones((n, 3)) if intensity_file == "ones" else nominal
    return true, true_i, file_dirs, file_i


def shade(normals, albedo, weights, materials, directions, intensities) -> np.ndarray:
    """(N, P, 3) radiance of pixels (normals (P, 3), albedo (P, 3), weights (P, K)) under distant
    lights of unit ``directions`` (N, 3) and ``intensities`` (N, 3), view (0, 0, 1)."""
    frame = tangent_frame(normals)
    wo = to_local(frame, np.array([0.0, 0.0, 1.0]))
    out = np.empty((len(directions), len(normals), 3))
    for k, (d, e) in enumerate(zip(directions, intensities, strict=True)):
        wi = to_local(frame, np.asarray(d, float))
        rho = albedo / math.pi
        for j, m in enumerate(materials):
            rho = rho + weights[:, j : j + 1] * m.eval(wi, wo)
        out[k] = rho * np.clip(wi[:, 2:3], 0, None) * np.asarray(e)
    return out


def render_set(shape: str = "sphere", width: int = 96, height: int = 96, n_lights: int = 12,
               seed: int = 0, *, intensity_file: str = "ones") -> SimImageSet:  # fmt: skip
    """Render the set (module doc): exposed so the `EXPOSURE_QUANTILE` holds, shot and read
    noise added, not yet clipped or quantised (`encode` does that)."""
    h, mask, normals = height_field(shape, width, height)
    albedo, weights = texture_maps(width, height, seed)
    mats = tuple(CookTorrance(diffuse=(0, 0, 0), specular=m["specular"], roughness=m["roughness"])
                 for m in MATERIALS)  # fmt: skip
    true_d, true_i, file_d, file_i = make_lights(n_lights, seed, intensity_file=intensity_file)
    lit = cast_shadows(h, mask, true_d)
    pix = shade(normals[mask], albedo[mask], weights[mask], mats, true_d, true_i)
    pix *= lit[:, mask][..., None]
    q, level = EXPOSURE_QUANTILE
    exposure = level / max(float(np.quantile(pix, q)), 1e-12)
    pix *= exposure
    rng = np.random.default_rng(seed + 2)
    pix = pix + rng.normal(size=pix.shape) * np.sqrt(np.clip(pix, 0, None) / FULL_WELL
                                                      + READ_NOISE**2)  # fmt: skip
    images = np.zeros((n_lights, height, width, 3))
    images[:, mask] = pix
    return SimImageSet(images, mask, normals, np.where(mask[..., None], albedo, 0.0),
                       np.where(mask[..., None], weights, 0.0), mats, true_d, true_i * exposure,
                       file_d, file_i, lit, h)  # fmt: skip


def _srgb_encode(x: np.ndarray) -> np.ndarray:
    return np.where(
        x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.clip(x, 0, None), 1 / 2.4) - 0.055
    )


def encode(images: np.ndarray, encoding: str) -> np.ndarray:
    """Integer code images (N, H, W, 3) uint8/uint16: clipped to [0, 1], encoded, quantised."""
    if encoding not in ENCODINGS:
        raise ConfigError(f"sim imageset: encoding {encoding!r} is unknown; valid: "
                          f"{', '.join(ENCODINGS)}")  # fmt: skip
    bits, curve = ENCODINGS[encoding]
    x = np.clip(images, 0.0, 1.0)
    if curve == "srgb":
        x = _srgb_encode(x)
    top = 2**bits - 1
    return np.rint(x * top).astype(np.uint8 if bits == 8 else np.uint16)


def _png_chunk(path: Path, kind: bytes, body: bytes) -> None:
    """Insert a chunk right after IHDR (the sRGB chunk says the file is sRGB-encoded)."""
    data = path.read_bytes()
    chunk = struct.pack(">I", len(body)) + kind + body
    chunk += struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    end = 8 + 8 + 13 + 4
    path.write_bytes(data[:end] + chunk + data[end:])


def _rows(path: Path, a: np.ndarray) -> None:
    path.write_text("".join(" ".join(f"{v:.9g}" for v in r) + "\n" for r in a))


def write_imageset(out, shape: str = "sphere", *, encoding: str = "linear16", width: int = 96,
                   height: int = 96, n_lights: int = 12, seed: int = 0,
                   intensity_file: str = "ones", tag_srgb: bool = True) -> SimImageSet:  # fmt: skip
    """Write the set to folder ``out`` (must not exist): the DiLiGenT files and ``truth/``
    (normals.exr and Normal_gt.mat, albedo.exr, weights-K.exr, materials.json with the true
    lights, lit-NNN.png cast-shadow masks). An sRGB encoding gets the PNG sRGB chunk when
    ``tag_srgb``."""
    import cv2
    import scipy.io

    from capture.exr import write_exr

    out = Path(out)
    if out.exists():
        raise InputError(f"{out}: exists already; write the image set into a new folder")
    s = render_set(shape, width, height, n_lights, seed, intensity_file=intensity_file)
    codes = encode(s.images, encoding)
    truth = out / "truth"
    truth.mkdir(parents=True)
    names = []
    for k, code in enumerate(codes):
        names.append(f"{k + 1:03d}.png")
        cv2.imwrite(str(out / names[-1]), np.ascontiguousarray(code[..., ::-1]))
        if tag_srgb and ENCODINGS[encoding][1] == "srgb":
            _png_chunk(out / names[-1], b"sRGB", b"\x00")
        cv2.imwrite(str(truth / f"lit-{k + 1:03d}.png"), s.lit[k].astype(np.uint8) * 255)
    (out / "filenames.txt").write_text("".join(f"{n}\n" for n in names))
    _rows(out / "light_directions.txt", s.file_directions)
    _rows(out / "light_intensities.txt", s.file_intensities)
    cv2.imwrite(str(out / "mask.png"), s.mask.astype(np.uint8) * 255)
    write_exr(truth / "normals.exr", s.normals.astype(np.float32))
    scipy.io.savemat(str(truth / "Normal_gt.mat"), {"Normal_gt": s.normals})
    write_exr(truth / "albedo.exr", s.albedo.astype(np.float32), {"rig:space": '"linear-sRGB"'})
    for k in range(s.weights.shape[2]):
        write_exr(truth / f"weights-{k + 1}.exr", s.weights[..., k].astype(np.float32))
    _rows(truth / "light_directions.txt", s.directions)
    _rows(truth / "light_intensities.txt", s.intensities)
    doc = {
        "shape": shape, "encoding": encoding, "size": [width, height], "lights": n_lights,
        "seed": seed, "intensity_file": intensity_file, "materials": list(MATERIALS),
        "colour_space": "linear-sRGB",
        "model": "rho = albedo / pi + sum_k weights_k * material_k; true light intensities in "
                 "the images' linear full-scale units",
        "clipped_fraction": float(np.mean(np.any(s.images[:, s.mask] >= 1.0, axis=2))),
        "cast_shadow_fraction": float(1.0 - s.lit[:, s.mask].mean()),
        "direction_error_deg": np.degrees(np.arccos(np.clip(np.sum(
            s.directions * s.file_directions, axis=1), -1, 1))).round(4).tolist(),
    }  # fmt: skip
    (truth / "materials.json").write_text(json.dumps(doc, indent=1))
    return s


__all__ = [
    "ENCODINGS",
    "INTENSITY_FILES",
    "MATERIALS",
    "SHAPES",
    "SimImageSet",
    "cast_shadows",
    "encode",
    "height_field",
    "make_lights",
    "render_set",
    "shade",
    "texture_maps",
    "write_imageset",
]
