"""Where a fit's rows observed the BRDF: a coverage record over (theta_h, theta_d) (pure numpy).

`observed_coverage` is stored in a single-image BRDF file's settings (docs/formats.md): the bins
of (u_h = sqrt(theta_h / 90 deg), theta_d) that some (pixel, lighting term) pair of the fit's rows
falls in, and the observed theta_d and theta_h ranges; everything else is extrapolated.
`frames_coverage` is the same record of a multi-frame fit (a session, a video): the union over
its frames, each frame's terms judged against its own strongest.
"""

from __future__ import annotations

import numpy as np

from reconstruct.envmap import Environment
from reconstruct.frames import tangent_frame
from reconstruct.system import lighting_terms

COVERAGE_BINS = (18, 18)  # (u_h = sqrt(theta_h / 90 deg), theta_d) uniform bins
COVERAGE_POWER = 0.01


def observed_coverage(normals, views, lighting, points=None, *, sample: int = 2000,
                      rng=0) -> dict:  # fmt: skip
    """Where a fit's rows observe the BRDF: a mask over (theta_h, theta_d) (bins of u_h =
    sqrt(theta_h / 90 deg) and of theta_d, `COVERAGE_BINS`) of the bins that some (pixel,
    lighting term) pair carrying >= `COVERAGE_POWER` of the strongest term's power falls in,
    and the observed theta_d range (degrees). JSON-able; stored in the BRDF file's settings."""
    n = np.asarray(normals, dtype=float)
    gen = np.random.default_rng(rng)
    idx = np.sort(gen.choice(n.shape[0], size=min(sample, n.shape[0]), replace=False))
    n = n[idx] / np.linalg.norm(n[idx], axis=1, keepdims=True)
    v = np.broadcast_to([0.0, 0.0, 1.0], n.shape) if views is None else np.asarray(views)[idx]
    if isinstance(lighting, Environment):
        dirs, weights = np.asarray(lighting.directions), np.asarray(lighting.weighted)
    else:
        dirs, weights = lighting_terms(
            lighting, None if points is None else np.asarray(points)[idx]
        )
    power = np.abs(np.asarray(weights, float)).mean(axis=-1)
    frames = tangent_frame(n)
    wo = np.einsum("pij,pj->pi", frames, v)
    if np.ndim(dirs) == 2:
        keep = power >= COVERAGE_POWER * power.max()
        wi = np.einsum("pij,dj->pdi", frames, np.asarray(dirs)[keep])
    else:
        keep = power >= COVERAGE_POWER * power.max(axis=1, keepdims=True)
        wi = np.einsum("pij,pdj->pdi", frames, np.asarray(dirs))
        wi = np.where(keep[..., None], wi, -1.0)
    wo_b = np.broadcast_to(wo[:, None, :], wi.shape)
    ok = (wi[..., 2] > 0) & (wo_b[..., 2] > 0)
    wi, wo_b = wi[ok], wo_b[ok]
    h = wi + wo_b
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    th = np.degrees(np.arccos(np.clip(h[:, 2], -1, 1)))
    td = np.degrees(np.arccos(np.clip(np.sum(wi * h, axis=1), -1, 1)))
    nh, nd = COVERAGE_BINS
    ih = np.minimum((np.sqrt(th / 90.0) * nh).astype(int), nh - 1)
    idd = np.minimum((td / 90.0 * nd).astype(int), nd - 1)
    mask = np.zeros(COVERAGE_BINS, dtype=bool)
    mask[ih, idd] = True
    return {
        "theta_d_observed_deg": [float(td.min()), float(td.max())] if td.size else [0.0, 0.0],
        "theta_h_observed_deg": [float(th.min()), float(th.max())] if th.size else [0.0, 0.0],
        "bins": list(COVERAGE_BINS),
        "theta_h_axis": "sqrt(theta_h / 90 deg), uniform bins",
        "theta_d_axis": "theta_d / 90 deg, uniform bins",
        "mask": ["".join("1" if m else "0" for m in row) for row in mask],
    }


def frames_coverage(frames, *, sample: int = 500) -> dict:
    """`observed_coverage` of a multi-frame fit: ``frames`` an iterable of frames (objects with
    ``normals`` (P, 3), ``views`` (P, 3) or None, ``lighting``, ``points`` (P, 3) or None, and
    optionally ``weight``: pixels of weight 0 observe nothing), up to ``sample`` pixels each;
    the bins are the union over the frames, the ranges the extremes, ``frames`` their number."""
    mask = np.zeros(COVERAGE_BINS, dtype=bool)
    td, th = [np.inf, -np.inf], [np.inf, -np.inf]
    count = 0
    for k, fr in enumerate(frames):
        use = np.ones(len(fr.normals), bool)
        w = getattr(fr, "weight", None)
        if w is not None and np.ndim(w) == 1:
            use = np.asarray(w) > 0
        if not use.any():
            continue

        def pick(a, use=use):
            return None if a is None else np.asarray(a)[use]

        rec = observed_coverage(pick(fr.normals), pick(fr.views), fr.lighting, pick(fr.points),
                                sample=sample, rng=k)  # fmt: skip
        count += 1
        if rec["theta_d_observed_deg"] == [0.0, 0.0] and not coverage_mask(rec).any():
            continue
        mask |= coverage_mask(rec)
        td = [
            min(td[0], rec["theta_d_observed_deg"][0]),
            max(td[1], rec["theta_d_observed_deg"][1]),
        ]
        th = [
            min(th[0], rec["theta_h_observed_deg"][0]),
            max(th[1], rec["theta_h_observed_deg"][1]),
        ]
    if not np.isfinite(td[0]):
        td, th = [0.0, 0.0], [0.0, 0.0]
    return {
        "theta_d_observed_deg": [float(td[0]), float(td[1])],
        "theta_h_observed_deg": [float(th[0]), float(th[1])],
        "bins": list(COVERAGE_BINS),
        "theta_h_axis": "sqrt(theta_h / 90 deg), uniform bins",
        "theta_d_axis": "theta_d / 90 deg, uniform bins",
        "mask": ["".join("1" if m else "0" for m in row) for row in mask],
        "frames": count,
    }


def coverage_mask(coverage: dict) -> np.ndarray:
    """The (theta_h, theta_d) bool mask of an `observed_coverage` record."""
    return np.array([[ch == "1" for ch in row] for row in coverage["mask"]], dtype=bool)


def recorded_theta_d_max(settings: dict) -> float | None:
    """The largest theta_d (degrees) a BRDF file records as observed: its ``observed`` entry, or
    the fit's coverage record (`observed_coverage`); None when it records neither."""
    observed = (settings.get("observed") or {}).get("theta_d_max_deg")
    if observed is None and settings.get("coverage"):
        observed = settings["coverage"].get("theta_d_observed_deg", [None, None])[1]
    return None if observed is None else float(observed)


__all__ = [
    "COVERAGE_BINS",
    "COVERAGE_POWER",
    "coverage_mask",
    "frames_coverage",
    "observed_coverage",
    "recorded_theta_d_max",
]
