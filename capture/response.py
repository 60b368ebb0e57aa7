"""Camera responses: code values of 8/16-bit images (and 8-bit videos) to linear radiance.

A response maps a code value c in [0, 1] (the integer code divided by its full scale) to
relative linear radiance in [0, 1]:

``linear``      L = c (raw-like data, DiLiGenT's 16-bit PNGs)
``srgb``        the IEC 61966-2-1 decoding: L = c / 12.92 for c <= 0.04045, else
                ((c + 0.055) / 1.055)^2.4 (phones, webcams, most 8-bit files)
``gamma:G``     L = c^G (G > 0)
``table``       a per-channel lookup of the 256 8-bit codes, recovered from exposure brackets
                with OpenCV's CalibrateDebevec or CalibrateRobertson (`recover_response`),
                normalised so that code 255 reads 1 (its scale is arbitrary, like the lights').

`pixel_validity` marks, per frame, the pixels a response cannot linearise: clipped (a channel at
or above ``CLIP_FRACTION`` of full scale) and near black (every channel below
``NEAR_BLACK_STEPS`` quantisation steps). `lambertian_consistency` is the data test for a
declared response: the response that makes the lit pixels of a photometric-stereo set most
consistent with a Lambertian (rank-3) image formation, in the spirit of radiometric
self-calibration from photometric stereo (Shi, Matsushita, Wu, Yeung, Tan, CVPR 2010);
`metadata_encoding` reads what the file itself says (PNG ``sRGB``/``gAMA``/``iCCP`` chunks, the
EXIF ColorSpace tag). Pure numpy apart from the two readers at the end.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import ConfigError, InputError

RESPONSE_KINDS = ("linear", "srgb", "gamma", "table")
#: a channel at or above this fraction of full scale is clipped (JPEG ringing and white balance
#: keep a saturated 8-bit pixel within a code or two of 255)
CLIP_FRACTION = 0.99
#: a pixel whose every channel is below this many quantisation steps holds no usable signal
NEAR_BLACK_STEPS = 2.0
#: a declared response is reported when another fits the Lambertian test this much better
CONSISTENCY_RATIO = 1.5
#: ``--response auto`` takes the data test's pick only when it is decisive: the better of linear
#: and sRGB fits to at most this median relative residual (clean 8-bit Lambertian sets: 0.002-0.003)
DECISIVE_RESIDUAL = 0.02
#: gammas the data test tries besides linear and sRGB
TEST_GAMMAS = tuple(np.round(np.arange(1.2, 3.01, 0.2), 2))

_SRGB_KNEE = 0.04045


@dataclass(frozen=True, eq=False)
class Response:
    """A camera response (see the module docstring). ``table`` is (256, C) for ``table``."""

    kind: str
    gamma: float | None = None
    table: np.ndarray | None = field(default=None, repr=False)
    source: str = ""

    @property
    def name(self) -> str:
        """The spelling `parse_response` reads back (``table`` for a recovered curve)."""
        return f"gamma:{self.gamma:g}" if self.kind == "gamma" else self.kind

    def to_linear(self, code: np.ndarray) -> np.ndarray:
        """Linear radiance (same shape) of code values in [0, 1] (last axis: channels)."""
        c = np.asarray(code, dtype=float)
        if self.kind == "linear":
            return c
        if self.kind == "srgb":
            return np.where(c <= _SRGB_KNEE, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
        if self.kind == "gamma":
            return np.clip(c, 0.0, None) ** self.gamma
        table = np.asarray(self.table, float)
        grid = np.arange(256) / 255.0
        out = np.empty_like(c)
        for ch in range(c.shape[-1]):
            out[..., ch] = np.interp(c[..., ch], grid, table[:, ch % table.shape[1]])
        return out

    def to_code(self, linear: np.ndarray) -> np.ndarray:
        """The inverse of `to_linear`: code values in [0, 1] of linear radiance in [0, 1]."""
        x = np.asarray(linear, dtype=float)
        if self.kind == "linear":
            return x
        if self.kind == "srgb":
            return np.where(
                x <= _SRGB_KNEE / 12.92, x * 12.92, 1.055 * np.clip(x, 0, None) ** (1 / 2.4) - 0.055
            )
        if self.kind == "gamma":
            return np.clip(x, 0.0, None) ** (1.0 / self.gamma)
        table = np.maximum.accumulate(np.asarray(self.table, float), axis=0)
        grid = np.arange(256) / 255.0
        out = np.empty_like(x)
        for ch in range(x.shape[-1]):
            out[..., ch] = np.interp(x[..., ch], table[:, ch % table.shape[1]], grid)
        return out

    def to_dict(self) -> dict:
        doc: dict = {"kind": self.kind, "name": self.name}
        if self.gamma is not None:
            doc["gamma"] = self.gamma
        if self.table is not None:
            doc["table"] = np.asarray(self.table, float).tolist()
        if self.source:
            doc["source"] = self.source
        return doc

    @classmethod
    def from_dict(cls, doc: dict) -> Response:
        kind = doc.get("kind")
        if kind == "table":
            table = np.asarray(doc.get("table"), float)
            return cls(
                "table", table=check_table(table, "response table"), source=doc.get("source", "")
            )
        if kind == "gamma" and doc.get("gamma") is not None:
            return parse_response(f"gamma:{float(doc['gamma'])!r}")
        return parse_response(doc.get("name", kind))


def check_table(table: np.ndarray, who: str) -> np.ndarray:
    """A (256, C) response table that rises from 0 (non-decreasing, finite), or InputError."""
    t = np.asarray(table, float)
    if t.ndim != 2 or t.shape[0] != 256 or not np.all(np.isfinite(t)):
        raise InputError(f"{who}: expected 256 finite values per channel, got shape {t.shape}")
    if np.any(np.diff(t, axis=0) < -1e-9 * np.abs(t).max()):
        raise InputError(f"{who}: the response decreases somewhere; a camera response rises")
    return t


def parse_response(text: str) -> Response:
    """``linear``, ``srgb`` or ``gamma:G`` (G > 0) as a `Response`; ConfigError otherwise."""
    t = str(text).strip().lower()
    if t in ("linear", "srgb"):
        return Response(t)
    if t.startswith("gamma:"):
        try:
            g = float(t[6:])
        except ValueError:
            g = float("nan")
        if np.isfinite(g) and g > 0:
            return Response("gamma", gamma=g)
        raise ConfigError(f"response {text!r}: the gamma must be a number > 0, e.g. gamma:2.2")
    raise ConfigError(
        f"response {text!r} is unknown; valid: linear, srgb, gamma:G (G > 0), "
        "debevec:DIR or robertson:DIR (exposure brackets)"
    )


# ------------------------------------------------------------------------------------- masks
def pixel_validity(code: np.ndarray, bits: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(clipped, near_black) boolean (H, W) masks of an image of code values in [0, 1].

    ``bits``: 8 or 16 for integer images; None for float images (EXR), which clip nowhere
    and are never quantised (both masks empty).
    """
    c = np.asarray(code, float)
    if c.ndim == 2:
        c = c[..., None]
    if bits is None:
        empty = np.zeros(c.shape[:2], bool)
        return empty, empty.copy()
    clipped = np.any(c >= CLIP_FRACTION, axis=2)
    near_black = np.all(c < NEAR_BLACK_STEPS / (2**bits - 1), axis=2)
    return clipped, near_black


# ------------------------------------------------------------------------------- data test
@dataclass(frozen=True)
class ConsistencyCheck:
    """The Lambertian data test: relative residual (median over pixels) per response name,
    the best response and the number of pixels used."""

    scores: dict[str, float]
    best: str
    pixels: int

    def worse_than_best(self, name: str) -> float:
        """How many times the best response's residual ``name``'s is."""
        return self.scores[name] / max(self.scores[self.best], 1e-300)

    def decisive(self) -> tuple[str | None, str]:
        """The pick of ``--response auto`` (``linear`` or ``srgb``) and why, or (None, why not).

        Decisive: the better of the two fits the Lambertian model to DECISIVE_RESIDUAL or less,
        the other fits CONSISTENCY_RATIO times worse, and no candidate (a gamma) fits
        CONSISTENCY_RATIO times better than the pick (so nothing better is ever reported).
        """
        lin, srgb = self.scores.get("linear", np.nan), self.scores.get("srgb", np.nan)
        if not (np.isfinite(lin) and np.isfinite(srgb)):
            return None, "the data test scored neither linear nor srgb"
        pick, other = ("srgb", "linear") if srgb < lin else ("linear", "srgb")
        scores = f"median residual linear {lin:.3g}, srgb {srgb:.3g}"
        if self.best not in (pick, other):
            scores += f", best {self.best} {self.scores[self.best]:.3g}"
        if self.worse_than_best(pick) > CONSISTENCY_RATIO:
            why = f"{self.best} fits {self.worse_than_best(pick):.1f}x better than {pick}"
        elif self.scores[pick] > DECISIVE_RESIDUAL:
            why = f"neither linear nor srgb makes the images Lambertian to {DECISIVE_RESIDUAL:g}"
        elif self.worse_than_best(other) / self.worse_than_best(pick) < CONSISTENCY_RATIO:
            why = f"{pick} is not {CONSISTENCY_RATIO:g}x better than {other}"
        else:
            return pick, scores
        return None, f"{why} ({scores})"


def lambertian_consistency(
    codes: np.ndarray,
    light_vectors: np.ndarray,
    valid: np.ndarray,
    *,
    candidates: tuple[Response, ...] | None = None,
    max_pixels: int = 2000,
    seed: int = 0,
) -> ConsistencyCheck:
    """Which response makes a photometric-stereo set most Lambertian.

    ``codes`` (N, P, C) code values in [0, 1] of P object pixels under N distant lights;
    ``light_vectors`` (N, 3) direction x intensity of each light; ``valid`` (N, P) samples that
    are neither clipped nor near black. Per candidate: linearise, and per pixel fit
    I_k = L_k . s by least squares over the samples lit above 5% of the pixel's brightest
    (attached shadows out), leaving out its brightest quarter (specular highlights); the score
    is the median relative residual ||L s - I|| / ||I|| over pixels with >= 5 such samples.
    """
    codes = np.asarray(codes, float)
    n, p = codes.shape[:2]
    if candidates is None:
        candidates = (
            Response("linear"),
            Response("srgb"),
            *(Response("gamma", gamma=float(g)) for g in TEST_GAMMAS),
        )
    rng = np.random.default_rng(seed)
    cols = np.arange(p) if p <= max_pixels else np.sort(rng.choice(p, max_pixels, replace=False))
    L = np.asarray(light_vectors, float)
    scores: dict[str, float] = {}
    used = 0
    ok = np.asarray(valid, bool)[:, cols]
    for resp in candidates:
        v = resp.to_linear(codes[:, cols]).mean(axis=2)  # (N, P')
        brightest = np.where(ok, v, 0.0).max(axis=0)
        lit = ok & (v > 0.05 * brightest)
        m = lit.sum(axis=0)
        # rank of each sample among the pixel's lit ones (0 = darkest); keep the darker 3/4
        rank = np.argsort(np.argsort(np.where(lit, v, -np.inf), axis=0), axis=0) - (n - m)
        w = (lit & (rank < np.maximum(5, np.ceil(0.75 * m)))).astype(float)
        usable = m >= 5
        M = np.einsum("np,ni,nj->pij", w, L, L)[usable]
        rhs = np.einsum("np,ni,np->pi", w, L, v)[usable]
        sol = np.linalg.solve(M + 1e-12 * np.eye(3), rhs[..., None])[..., 0]
        wu, vu = w[:, usable], v[:, usable]
        resid = np.sqrt((wu * (L @ sol.T - vu) ** 2).sum(axis=0))
        res = resid / np.maximum(np.sqrt((wu * vu**2).sum(axis=0)), 1e-300)
        scores[resp.name] = float(np.median(res)) if res.size else float("nan")
        used = max(used, int(usable.sum()))
    finite = {k: v for k, v in scores.items() if np.isfinite(v)}
    if not finite:
        raise InputError(
            "response check: no object pixel is lit (above near black, unclipped) under 5 or "
            "more lights; it needs a photometric-stereo set"
        )
    best = min(finite, key=finite.get)
    return ConsistencyCheck(scores, best, used)


# ------------------------------------------------------------------------ brackets (OpenCV)
def recover_response(images: list[np.ndarray], times_s: list[float], method: str) -> Response:
    """The response of an 8-bit camera from an exposure bracket of one static scene.

    ``images``: (H, W, 3) uint8, ``times_s`` their exposure times; ``method`` ``debevec`` or
    ``robertson`` (OpenCV's CalibrateDebevec / CalibrateRobertson, 8-bit only). The curve is
    made non-decreasing and scaled so that code 255 reads 1.
    """
    import cv2

    if method not in ("debevec", "robertson"):
        raise ConfigError(f"response recovery {method!r} is unknown; valid: debevec, robertson")
    if len(images) < 2 or len(images) != len(times_s):
        raise InputError(
            f"{method}: needs 2 or more bracketed images with one exposure time each "
            f"(got {len(images)} images, {len(times_s)} times)"
        )
    for k, im in enumerate(images):
        if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3:
            raise InputError(
                f"{method}: bracket image {k} is {im.dtype} {im.shape}; OpenCV recovers the "
                "response of 8-bit RGB images only"
            )
    times = np.asarray(times_s, np.float32)
    if np.any(~np.isfinite(times)) or np.any(times <= 0) or len(set(times.tolist())) < 2:
        raise InputError(f"{method}: exposure times {times.tolist()} must be > 0 and differ")
    calib = cv2.createCalibrateDebevec() if method == "debevec" else cv2.createCalibrateRobertson()
    bgr = [np.ascontiguousarray(im[..., ::-1]) for im in images]
    curve = calib.process(bgr, times)[:, 0, ::-1].astype(float)  # (256, 3) RGB
    codes = np.arange(256)
    for ch in range(3):  # codes the bracket never showed (Robertson: NaN) from their neighbours
        ok = np.isfinite(curve[:, ch])
        if not ok.any():
            raise InputError(f"{method}: no response recovered (the bracket shows no usable codes)")
        curve[:, ch] = np.interp(codes, codes[ok], curve[ok, ch])
    curve = np.maximum.accumulate(np.clip(curve, 0.0, None), axis=0)
    curve = curve / curve[255]
    return Response("table", table=curve, source=method)


# ------------------------------------------------------------------------------- metadata
def metadata_encoding(path: str | Path) -> str | None:
    """What an image file says about its encoding: ``srgb`` (PNG sRGB chunk, EXIF ColorSpace
    1, a JPEG), ``gamma:G`` (PNG gAMA), ``icc:NAME`` (an embedded ICC profile), or None."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".png":
        return _png_encoding(path)
    if suffix in (".jpg", ".jpeg", ".tif", ".tiff"):
        from PIL import Image

        with Image.open(path) as im:
            if im.getexif().get(0xA001) == 1 or im.getexif().get_ifd(0x8769).get(0xA001) == 1:
                return "srgb"
            if im.info.get("icc_profile"):
                return "icc:embedded"
        return "srgb" if suffix in (".jpg", ".jpeg") else None  # JPEG/JFIF means sRGB
    return None


def _png_encoding(path: Path) -> str | None:
    data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    pos, found = 8, {}
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"IDAT" or kind == b"IEND":
            break
        found[kind] = body
        pos += 12 + length
    if b"sRGB" in found:
        return "srgb"
    if b"iCCP" in found:
        return "icc:" + found[b"iCCP"].split(b"\0", 1)[0].decode("latin-1")
    if b"gAMA" in found and len(found[b"gAMA"]) == 4:
        file_gamma = struct.unpack(">I", found[b"gAMA"])[0] / 100000.0
        if file_gamma > 0:
            return f"gamma:{1.0 / file_gamma:.3g}"
    return None


__all__ = [
    "CLIP_FRACTION",
    "CONSISTENCY_RATIO",
    "DECISIVE_RESIDUAL",
    "NEAR_BLACK_STEPS",
    "RESPONSE_KINDS",
    "ConsistencyCheck",
    "Response",
    "check_table",
    "lambertian_consistency",
    "metadata_encoding",
    "parse_response",
    "pixel_validity",
    "recover_response",
]
