"""Merging exposure brackets of linear raw frames into one HDR image (pure numpy).

Input frames are scene-linear camera RGB as capture.raw makes them, X = (DN - black) / (white -
black), with exposure times t (s). Each unsaturated sample estimates the radiance R = X / t (in
"white levels per second"); the merge is the weighted mean of those estimates,
``R = sum_i w_i X_i / t_i / sum_i w_i``, with saturated samples given zero weight.

Weightings (registry ``WEIGHTINGS``, selected with ``method=``):

- ``noise-optimal`` (default): inverse variance of X_i / t_i under the sensor's noise model,
  ``w = t^2 / (g t R + s_r^2)`` in DN (g: gain in DN per electron, s_r: read noise in DN, R the
  signal rate in DN/s), evaluated at a first estimate of R (the ``exposure`` merge), so that the
  weights do not correlate with each sample's own noise (NOTES.md).
- ``exposure``: ``w = t``, i.e. ``sum X_i / sum t_i``: optimal under shot noise alone.
- ``hat``: Debevec & Malik's triangle on X (0 at 0 and at 1, 1 at 0.5), times t so that it weighs
  estimates rather than values.
- ``uniform``: every unsaturated sample alike.

A pixel saturated in every frame is marked invalid and gets the lower bound X / t of its shortest
exposure.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rig.errors import ConfigError, InputError


@dataclass(frozen=True)
class NoiseModel:
    """A linear sensor's noise in DN: variance = gain_dn_per_e * signal_dn + read_noise_dn^2.

    ``scale_dn``: DN of X = 1 (white - black), converting X to DN.
    """

    gain_dn_per_e: float
    read_noise_dn: float
    scale_dn: float

    def __post_init__(self):
        if not (self.gain_dn_per_e > 0 and self.read_noise_dn >= 0 and self.scale_dn > 0):
            raise ConfigError(
                f"HDR noise model {self}: needs gain > 0 DN/e-, read noise >= 0 DN, scale > 0 DN"
            )


@dataclass(frozen=True)
class HdrImage:
    """A merged bracket.

    ``radiance``: (H, W, C) float32, X per second (white levels / s), camera RGB;
    ``weight``: (H, W, C) float32, the sum of weights (for noise-optimal: 1 / variance of the
    estimate, in (s / white level)^2); ``valid``: (H, W) bool, not saturated in every frame;
    ``exposures_s``: the bracket.
    """

    radiance: np.ndarray
    weight: np.ndarray
    valid: np.ndarray
    exposures_s: tuple[float, ...]
    method: str


Weighting = Callable[[np.ndarray, np.ndarray, np.ndarray, NoiseModel | None], np.ndarray]


def _w_uniform(x, t, rate, noise):
    return np.ones_like(x)


def _w_exposure(x, t, rate, noise):
    return np.broadcast_to(np.asarray(t, dtype=float), x.shape)  # read-only view, no copy


def _w_hat(x, t, rate, noise):
    return np.clip(1.0 - np.abs(2.0 * x - 1.0), 0.0, None) * t


def _w_noise_optimal(x, t, rate, noise):
    if noise is None:
        raise ConfigError(
            "HDR method 'noise-optimal' needs the sensor's noise model (gain in DN per electron, "
            "read noise in DN); pass noise=NoiseModel(...) or use method='exposure'"
        )
    s = noise.scale_dn
    # variance of X: (gain * expected signal in DN + read noise^2) / scale^2, formed in place
    var_x = np.clip(rate, 0.0, None) * (noise.gain_dn_per_e * s) * t
    var_x += noise.read_noise_dn**2
    var_x /= s**2
    return np.divide(t**2, var_x, out=var_x)


WEIGHTINGS: dict[str, Weighting] = {
    "noise-optimal": _w_noise_optimal,
    "exposure": _w_exposure,
    "hat": _w_hat,
    "uniform": _w_uniform,
}


def _weighted_rate(x, t, use, w):
    w = w * use  # a new array: saturated samples weigh 0
    wsum = w.sum(axis=0)
    w *= x
    w /= t
    num = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(wsum > 0, num / np.where(wsum > 0, wsum, 1.0), 0.0)
    return rate, wsum


def merge_exposures(
    images: Sequence[np.ndarray] | np.ndarray,
    exposures_s: Sequence[float],
    saturated: Sequence[np.ndarray] | np.ndarray | None = None,
    *,
    method: str = "noise-optimal",
    noise: NoiseModel | None = None,
) -> HdrImage:
    """Merge N linear frames (N, H, W, C) exposed ``exposures_s`` (N,) seconds into one image.

    ``saturated``: (N, H, W) or (N, H, W, C) bool masks from the raw DN (True = excluded).
    Returns an :class:`HdrImage` in X per second. Pure.
    """
    if method not in WEIGHTINGS:
        raise ConfigError(f"HDR method {method!r} is unknown; valid: {', '.join(WEIGHTINGS)}")
    x = np.asarray(images, dtype=float)
    if x.ndim == 3:
        x = x[..., None]
    if x.ndim != 4 or x.shape[0] < 1:
        raise InputError(f"HDR: images of shape {x.shape}; expected (N, H, W, C) with N >= 1")
    t = np.asarray(exposures_s, dtype=float).reshape(-1)
    if t.shape[0] != x.shape[0] or not np.all(t > 0):
        raise InputError(
            f"HDR: {t.shape[0]} exposure times for {x.shape[0]} frames; need one positive time "
            "(s) per frame"
        )
    t4 = t[:, None, None, None]
    if saturated is None:
        sat = np.zeros(x.shape, bool)
    else:
        sat = np.asarray(saturated, dtype=bool)
        if sat.ndim == 3:
            sat = sat[..., None]
        if sat.shape[:3] != x.shape[:3]:
            raise InputError(f"HDR: saturation masks {sat.shape} do not match images {x.shape}")
        sat = np.broadcast_to(sat, x.shape)
    use = ~sat
    rate, wsum = _weighted_rate(x, t4, use, _w_exposure(x, t4, None, noise))
    if method != "exposure":
        w = WEIGHTINGS[method](x, t4, rate[None], noise)
        rate, wsum = _weighted_rate(x, t4, use, w)
    valid = use.any(axis=0).all(axis=-1)
    # saturated everywhere: the shortest exposure's clipped value is a lower bound
    shortest = int(np.argmin(t))
    lower = x[shortest] / t[shortest]
    none = ~use.any(axis=0)
    rate = np.where(none, lower, rate)
    return HdrImage(
        rate.astype(np.float32), wsum.astype(np.float32), valid, tuple(float(v) for v in t), method
    )


def bracket_information(
    rate: np.ndarray, exposures_s: Sequence[float], noise: NoiseModel
) -> np.ndarray:
    """Inverse variance (s / white level)^2 of the noise-optimal merge of a bracket at signal
    rate ``rate`` (any shape, X per second): ``sum_i t_i^2 / var(X_i)`` over the exposures with
    X_i = rate t_i < 1 (unsaturated); a rate saturated in every exposure gets the information of
    the shortest one at full scale (X = 1)."""
    rate = np.clip(np.asarray(rate, dtype=float), 0.0, None)
    times = np.asarray(exposures_s, dtype=float)
    info = np.zeros_like(rate)
    for t in times:
        info += np.where(rate * t < 1.0, _w_noise_optimal(None, t, rate, noise), 0.0)
    shortest = float(times.min())
    floor = float(_w_noise_optimal(None, shortest, np.full(1, 1.0 / shortest), noise)[0])
    return np.where(info > 0, info, floor)


__all__ = ["WEIGHTINGS", "HdrImage", "NoiseModel", "bracket_information", "merge_exposures"]
