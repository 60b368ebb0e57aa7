"""PNG quality reports of each calibration step (matplotlib, Agg backend; I/O at the edge)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from calibrate.camera import CameraCalibration
from calibrate.lights import LightCalibration
from calibrate.normals import PhotometricStereo
from calibrate.probe import ProbeEnvironment
from calibrate.turntable import TurntableCalibration
from reconstruct.envmap import direction_to_latlong


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path


def _tone(img: np.ndarray) -> np.ndarray:
    img = np.clip(np.asarray(img, float), 0, None)
    top = np.percentile(img, 99) if img.size else 1.0
    return np.clip(img / max(top, 1e-12), 0, 1) ** (1 / 2.2)


def plot_camera(cal: CameraCalibration, path: str | Path) -> Path:
    """Residual vectors over the image, the residual cloud, per-view RMS and the coverage grid."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    w, h = cal.camera.image_size
    scale = 0.25 * w / max(np.abs(cal.residuals).max(), 1e-9)
    a = ax[0, 0]
    a.quiver(
        cal.points[:, 0], cal.points[:, 1], cal.residuals[:, 0] * scale, -cal.residuals[:, 1] * scale,
        angles="xy", scale_units="xy", scale=1, width=0.002,
    )  # fmt: skip
    a.set_xlim(0, w)
    a.set_ylim(h, 0)
    a.set_title(f"reprojection residuals (x{scale:.0f}); RMS {cal.rms:.3f} px")
    a = ax[0, 1]
    a.scatter(cal.residuals[:, 0], cal.residuals[:, 1], s=3, alpha=0.5)
    a.add_patch(plt.Circle((0, 0), cal.p95_error, fill=False, color="r", label="95th pct"))
    a.set_aspect("equal")
    a.set_title(f"residuals (px): mean {cal.mean_error:.3f}, 95% {cal.p95_error:.3f}")
    a.legend()
    a = ax[1, 0]
    a.bar(range(len(cal.per_view_rms)), cal.per_view_rms)
    a.set_xticks(range(len(cal.used)), [str(i) for i in cal.used])
    a.set_xlabel("view")
    a.set_ylabel("RMS (px)")
    title = "per-view RMS"
    if cal.holdout_rms is not None:
        title += f"; held-out RMS {cal.holdout_rms:.3f} px (views {list(cal.holdout_views)})"
    if cal.rejected:
        title += f"; rejected {list(cal.rejected)}"
    a.set_title(title, fontsize=9)
    a = ax[1, 1]
    im = a.imshow(cal.coverage, cmap="viridis")
    fig.colorbar(im, ax=a)
    a.set_title(f"corners per image cell ({100 * cal.coverage_fraction:.0f}% of cells)")
    fig.tight_layout()
    return _save(fig, path)


def plot_probe(pe: ProbeEnvironment, path: str | Path, features: np.ndarray | None = None) -> Path:
    """The recovered lat-long map (tone-mapped) and where the ball saw it."""
    fig, ax = plt.subplots(1, 2, figsize=(12, 3.6))
    ax[0].imshow(_tone(pe.environment.radiance), extent=(0, 1, 1, 0))
    if features is not None:
        r, c = direction_to_latlong(features, pe.environment.height, pe.environment.width)
        ax[0].plot((c + 0.5) / pe.environment.width, (r + 0.5) / pe.environment.height, "r+", ms=12)
    ax[0].set_title("environment (u, v); + = features found")
    ax[1].imshow(pe.coverage, extent=(0, 1, 1, 0), cmap="gray")
    ax[1].set_title(f"seen by the ball: {100 * pe.coverage_fraction:.1f}% ({pe.n_views} view(s))")
    fig.tight_layout()
    return _save(fig, path)


def plot_lights(cal: LightCalibration, path: str | Path) -> Path:
    """LED directions (azimuth from +Z toward +X, elevation) and their irradiance."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    d = cal.directions[cal.found]
    az = np.degrees(np.arctan2(d[:, 0], d[:, 2]))
    el = np.degrees(np.arcsin(np.clip(d[:, 1], -1, 1)))
    idx = np.flatnonzero(cal.found)
    ax[0].scatter(az, el)
    for i, x, y in zip(idx, az, el, strict=True):
        ax[0].annotate(str(i), (x, y), fontsize=7)
    ax[0].set_xlabel("azimuth from +Z (deg)")
    ax[0].set_ylabel("elevation (deg)")
    ax[0].set_title(f"{cal.found.sum()} of {len(cal.found)} LEDs")
    if cal.irradiance is not None:
        ax[1].bar(idx, cal.irradiance[cal.found].mean(axis=1))
        ax[1].set_title("irradiance at the object centre (image units)")
    else:
        ax[1].set_title("irradiance: not calibrated (no diffuse ball)")
    ax[1].set_xlabel("LED")
    fig.tight_layout()
    return _save(fig, path)


def plot_normals(
    normals: np.ndarray, path: str | Path, ps: PhotometricStereo | None = None
) -> Path:
    """The normal map ((n + 1) / 2 as RGB) and, for photometric stereo, the residual."""
    n = 2 if ps is not None else 1
    fig, ax = plt.subplots(1, n, figsize=(5 * n, 4), squeeze=False)
    mask = np.linalg.norm(normals, axis=2) > 0.5
    rgb = np.where(mask[..., None], (normals + 1) / 2, 0.0)
    ax[0, 0].imshow(np.clip(rgb, 0, 1))
    ax[0, 0].set_title(f"normals ({mask.sum()} pixels)")
    if ps is not None:
        im = ax[0, 1].imshow(np.where(ps.mask, ps.residual, np.nan), cmap="magma")
        fig.colorbar(im, ax=ax[0, 1])
        ax[0, 1].set_title("photometric stereo residual (relative)")
    fig.tight_layout()
    return _save(fig, path)


def plot_normals_change(before: np.ndarray, after: np.ndarray, path: str | Path) -> Path:
    """Normal maps before and after refinement ((n + 1) / 2 as RGB) and the angle between them
    (deg) per pixel (`rig calibrate normals --refine`)."""
    fig, ax = plt.subplots(1, 3, figsize=(14, 4), squeeze=False)
    mask = np.linalg.norm(before, axis=2) > 0.5
    for a, nm, title in ((ax[0, 0], before, "Lambertian photometric stereo"),
                         (ax[0, 1], after, "refined with the material")):  # fmt: skip
        a.imshow(np.clip(np.where(mask[..., None], (nm + 1) / 2, 0.0), 0, 1))
        a.set_title(title)
    c = np.linalg.norm(np.cross(before, after), axis=2)
    ang = np.degrees(np.arctan2(c, np.sum(before * after, axis=2)))
    im = ax[0, 2].imshow(np.where(mask, ang, np.nan), cmap="magma")
    fig.colorbar(im, ax=ax[0, 2])
    ax[0, 2].set_title(f"change (deg), median {np.median(ang[mask]):.2f}")
    fig.tight_layout()
    return _save(fig, path)


def plot_turntable(tt: TurntableCalibration, path: str | Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4))
    order = np.argsort(tt.commanded_deg, kind="stable")  # joined in angle, not capture, order
    ax.plot(np.asarray(tt.commanded_deg)[order], np.asarray(tt.residual_deg)[order], "o-")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("commanded angle (deg)")
    ax.set_ylabel("measured - scale x commanded (deg)")
    ax.set_title(f"turntable: scale {tt.scale:.4f}, offset {tt.offset_deg:.3f} deg")
    fig.tight_layout()
    return _save(fig, path)


__all__ = [
    "plot_camera",
    "plot_lights",
    "plot_normals",
    "plot_normals_change",
    "plot_probe",
    "plot_turntable",
]
