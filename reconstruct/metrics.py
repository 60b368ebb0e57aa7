"""How good a fitted BRDF is, in one colour space and one unit (DESIGN.md colour contract).

* `frame_errors`: every frame predicted under its own calibrated lighting (rows A x, the same
  system matrix the fit used, unweighted) against its measured pixels: relative RMSE per frame,
  per frame class (``Frame.kind``: LED, environment, ...) and pooled. Pooled is one number over
  all pixels of all frames, so bright frames dominate it; the per-frame median says how well a
  typical frame is reproduced.
* `novel_lighting_error`: the fit and a reference BRDF rendered on a sphere under lighting not
  used in the fit, compared in the reference's colour space with no scale; the per-channel
  least-squares factor is returned beside it as a diagnostic that should read 1.00.
* `negative_fraction_merl`: the fraction of rho values below zero at the MERL bin centres
  that lie above both horizons (every channel).

Pure numpy: no files, no printing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from reconstruct.colourspace import canonical_space
from reconstruct.frames import half_diff_to_io
from reconstruct.merl import bin_centres
from reconstruct.multiframe import get_frame
from reconstruct.render import render, render_sphere_normals
from reconstruct.system import assemble


def rel_rmse(pred: np.ndarray, ref: np.ndarray) -> float:
    """sqrt(mean((pred - ref)^2)) / sqrt(mean(ref^2))."""
    pred, ref = np.asarray(pred, float), np.asarray(ref, float)
    return float(np.sqrt(np.mean((pred - ref) ** 2)) / max(np.sqrt(np.mean(ref**2)), 1e-300))


def predict(brdf, normals, views, lighting, points=None) -> np.ndarray:
    """Radiance (P, C) of a fitted BRDF (basis + coefficients) at pixels with world normals
    (P, 3): the system matrix times the coefficients (compiled for halfdiff), not ``eval``."""
    A = assemble(brdf.basis, normals, views, lighting, points=points)
    coef = np.broadcast_to(brdf.coefficients, (A.shape[0], brdf.coefficients.shape[1]))
    return np.stack([A[c] @ coef[c] for c in range(A.shape[0])], axis=1)


def predict_frame(brdf, frame) -> np.ndarray:
    """Predicted pixels (P, C) of a `Frame` under its own lighting: A @ x per channel."""
    return predict(brdf, frame.normals, frame.views, frame.lighting, frame.points)


@dataclass(frozen=True)
class FrameErrors:
    """Relative RMSE per frame (F,), the frames' names and kinds, pooled over all pixels, and
    the median per frame class."""

    errors: np.ndarray
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    pooled: float

    @property
    def median(self) -> float:
        return float(np.median(self.errors))

    @property
    def max(self) -> float:
        return float(np.max(self.errors))

    def by_kind(self) -> dict[str, dict[str, float]]:
        """{kind: {"frames", "median", "max"}} for each frame class."""
        out = {}
        for k in sorted(set(self.kinds)):
            e = self.errors[np.array(self.kinds) == k]
            out[k or "frames"] = {"frames": int(e.size), "median": float(np.median(e)),
                                  "max": float(e.max())}  # fmt: skip
        return out


def valid_pixels(frame) -> np.ndarray:
    """(P,) bool: the frame's valid pixels (weight > 0: not clipped, near black or shadowed)."""
    return np.broadcast_to(np.asarray(frame.weight, float) > 0, (frame.n_pixels,))


def frame_errors(brdf, frames, progress: Callable[[int, int], object] | None = None) -> FrameErrors:
    """`FrameErrors` of ``brdf`` on every frame of a list or `FrameSource` (see module doc)."""
    errs, names, kinds = [], [], []
    sq_err = sq_ref = 0.0
    n = len(frames)
    for i in range(n):
        fr = get_frame(frames, i)
        ok = valid_pixels(fr)  # a pixel of weight 0 is not valid in this frame
        pred, meas = predict_frame(brdf, fr)[ok], fr.pixels[ok]
        errs.append(rel_rmse(pred, meas))
        names.append(fr.name)
        kinds.append(fr.kind)
        sq_err += float(np.sum((pred - meas) ** 2))
        sq_ref += float(np.sum(meas**2))
        if progress is not None:
            progress(i + 1, n)
    pooled = float(np.sqrt(sq_err / max(sq_ref, 1e-300)))
    return FrameErrors(np.asarray(errs), tuple(names), tuple(kinds), pooled)


@dataclass(frozen=True)
class NovelError:
    """Relative RMSE of the fit against the reference, unscaled; ``channel_factor`` (3,) the
    per-channel least-squares factor that would best match them (a diagnostic: 1.00 when the
    fit has the reference's colour and power); ``fit``, ``reference`` the renders (H, W, 3)."""

    rel_rmse: float
    channel_factor: np.ndarray
    fit: np.ndarray
    reference: np.ndarray


def novel_lighting_error(brdf, reference, lighting, *, size: int = 96, space=None) -> NovelError:
    """Render ``brdf`` and ``reference`` (any BRDF with ``eval``) on an orthographic sphere of
    ``size`` pixels under ``lighting`` (distant, in the reference's colour space ``space``,
    default the reference's ``colour_space`` or linear sRGB) and compare them unscaled."""
    space = canonical_space(space or getattr(reference, "colour_space", "linear-sRGB"))
    fit = brdf.in_space(space) if hasattr(brdf, "in_space") else brdf
    n = render_sphere_normals(size)
    mask = np.linalg.norm(n, axis=2) > 0.5

    def draw(b):
        if hasattr(b, "basis") and hasattr(b, "coefficients"):
            out = np.zeros((size, size, 3))
            out[mask] = predict(b, n[mask], None, lighting) * np.ones(3)
            return out
        return render(b, n, lighting)

    p, t = draw(fit), draw(reference)
    pm, tm = p[mask], t[mask]
    factor = np.sum(pm * tm, axis=0) / np.maximum(np.sum(pm * pm, axis=0), 1e-300)
    return NovelError(rel_rmse(pm, tm), factor, p, t)


def negative_fraction_merl(brdf, chunk: int = 1 << 17) -> float:
    """Fraction of rho values (all channels) below zero at the valid MERL bin centres."""
    th, td, pd = (a.reshape(-1) for a in bin_centres())
    neg = total = 0
    for s in range(0, th.size, chunk):
        wi, wo = half_diff_to_io(th[s : s + chunk], td[s : s + chunk], pd[s : s + chunk])
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        v = np.asarray(brdf.eval(wi[ok], wo[ok]))
        neg += int(np.count_nonzero(v < 0))
        total += v.size
    return neg / max(total, 1)


__all__ = [
    "FrameErrors",
    "NovelError",
    "frame_errors",
    "negative_fraction_merl",
    "novel_lighting_error",
    "predict",
    "predict_frame",
    "rel_rmse",
    "valid_pixels",
]
