"""The report's own plots: BRDF slices and polar lobes (radial labels that do not overlap), the
turntable residual against the commanded angle (in angle order), the first screen's panels
and strips of sphere renders at their native resolution. Matplotlib, Agg, PNG bytes out."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rig.pipeline.plots import lobe_axes
from rig.report.html import figure_png, tonemap

#: incidence angles (deg) of the polar lobes
LOBE_INCIDENCES_DEG = (0, 30, 60)


def lobes(polar, brdf) -> None:
    """rho cos(theta_o) (green, 1/sr) in the plane of incidence at `LOBE_INCIDENCES_DEG`."""
    from reconstruct.frames import from_spherical

    ang = np.radians(np.linspace(-89, 89, 357))
    for inc in LOBE_INCIDENCES_DEG:
        wi = from_spherical(np.radians(inc), np.pi)
        wo = from_spherical(np.abs(ang), np.where(ang >= 0, 0.0, np.pi))
        rho = np.asarray(brdf.eval(np.broadcast_to(wi, wo.shape), wo))[:, 1] * np.cos(ang)
        polar.plot(ang, np.clip(rho, 0, None), label=f"θi={inc}°")
    polar.set_ylim(0, None)
    lobe_axes(polar)
    polar.set_title("lobes ρ cos θo (1/sr), plane of incidence", fontsize=10)
    polar.legend(loc="lower left", bbox_to_anchor=(0.0, -0.12), fontsize=7, ncol=3, frameon=False)


def brdf_slices_png(brdf, title: str = "") -> bytes:
    """theta_h slices, theta_d slices (phi_d = 90 deg) and the polar lobes of ``brdf`` (its
    green channel, 1/sr, in linear sRGB when the BRDF knows its space)."""
    from reconstruct.frames import half_diff_to_io

    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    fig = plt.figure(figsize=(13, 3.9))
    ax_h = fig.add_subplot(1, 3, 1)
    ax_d = fig.add_subplot(1, 3, 2)
    polar = fig.add_subplot(1, 3, 3, projection="polar")
    th = np.radians(np.linspace(0, 89.5, 180))
    for td_deg in (5, 30, 60):
        wi, wo = half_diff_to_io(th, np.radians(td_deg), np.pi / 2)
        rho = np.asarray(brdf.eval(wi, wo))[:, 1]
        ax_h.semilogy(np.degrees(th), np.clip(rho, 1e-4, None), label=f"θd={td_deg}°")
    ax_h.set(xlabel="θh (deg)", ylabel="ρ green (1/sr)", title="θh slices (φd = 90°)")
    for th_deg in (0, 10, 30):
        wi, wo = half_diff_to_io(np.radians(th_deg), th, np.pi / 2)
        rho = np.asarray(brdf.eval(wi, wo))[:, 1]
        ax_d.semilogy(np.degrees(th), np.clip(rho, 1e-4, None), label=f"θh={th_deg}°")
    ax_d.set(xlabel="θd (deg)", ylabel="ρ green (1/sr)", title="θd slices (φd = 90°)")
    for a in (ax_h, ax_d):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    lobes(polar, brdf)
    fig.suptitle(f"{title} (ρ in 1/sr, linear sRGB)" if title else "ρ in 1/sr, linear sRGB")
    fig.tight_layout()
    return figure_png(fig)


def turntable_axes(ax, commanded_deg: Sequence[float], residual_deg: Sequence[float],
                   scale: float, offset_deg: float) -> None:  # fmt: skip
    """The turntable's residual per view against the commanded angle, joined in angle order
    (the capture order zig-zags)."""
    c = np.asarray(commanded_deg, float)
    r = np.asarray(residual_deg, float)
    order = np.argsort(c, kind="stable")
    ax.plot(c[order], r[order], "o-")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("commanded angle (deg)")
    ax.set_ylabel("measured - scale x commanded (deg)")
    ax.set_title(f"turntable: scale {scale:.4f}, offset {offset_deg:.3f} deg", fontsize=10)
    ax.grid(alpha=0.3)


def turntable_png(commanded_deg: Sequence[float], residual_deg: Sequence[float], scale: float,
                  offset_deg: float) -> bytes:  # fmt: skip
    """`turntable_axes` as PNG bytes."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    turntable_axes(ax, commanded_deg, residual_deg, scale, offset_deg)
    fig.tight_layout()
    return figure_png(fig)


def _crop(image: np.ndarray) -> np.ndarray:
    lit = np.linalg.norm(np.asarray(image, float), axis=2) > 0
    if not lit.any():
        return image
    rows, cols = np.nonzero(lit)
    return image[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]


def first_screen_png(
    measured: tuple[str, np.ndarray, np.ndarray, float] | None,
    spheres: Mapping[str, tuple[np.ndarray, float | None]],
) -> bytes:
    """One strip: a measured frame and the fit under the same lighting (same exposure), then
    the fitted material on a sphere under each map (own exposure each), every panel titled
    with its number. ``measured`` = (frame name, measured image, fitted image, relative RMSE);
    ``spheres`` = {map name: (linear-sRGB image, relative RMSE vs the truth or None)}."""
    panels: list[tuple[str, np.ndarray]] = []
    if measured is not None:
        name, meas, fit, err = measured
        lit = meas[meas > 0]
        exposure = 0.9 / max(float(np.percentile(lit, 99)), 1e-12) if lit.size else 1.0
        panels.append((f"measured: {name}", tonemap(_crop(meas), exposure=exposure)))
        panels.append((f"fitted, same lighting\n{err:.1%} relative RMSE",
                       tonemap(_crop(fit), exposure=exposure)))  # fmt: skip
    for env, (img, err) in spheres.items():
        extra = f"\n{err:.1%} vs the true material" if err is not None else "\n(no ground truth)"
        panels.append((f"fitted material under '{env}'{extra}", tonemap(img)))
    if not panels:
        panels.append(("nothing to show", np.zeros((8, 8, 3), np.uint8)))
    height_px = max(p.shape[0] for _, p in panels)
    widths = [p.shape[1] * height_px / p.shape[0] for _, p in panels]
    dpi = 100
    fig, axes = plt.subplots(
        1, len(panels), figsize=(sum(widths) / dpi + 0.3 * len(panels), height_px / dpi + 0.6),
        gridspec_kw={"width_ratios": widths}, squeeze=False,
    )  # fmt: skip
    for ax, (title, img) in zip(axes[0], panels, strict=True):
        ax.imshow(img, interpolation="antialiased")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    return figure_png(fig)


__all__ = [
    "brdf_slices_png",
    "first_screen_png",
    "lobe_axes",
    "lobes",
    "turntable_axes",
    "turntable_png",
]
