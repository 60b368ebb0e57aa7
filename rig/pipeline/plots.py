"""Figures of fitted BRDFs: `plot_brdf` (slices, lobes and rendered spheres; ``rig brdf plot`` and
the report) and `convergence_plot` (a spatially varying fit's objective). matplotlib is imported
when a figure is drawn (Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reconstruct.frames import from_spherical, half_diff_to_io
from reconstruct.render import render, render_sphere_normals
from sim.environments import make_environment


def plot_brdf(brdf, out: str | Path, *, title: str = "", size: int = 64) -> Path:
    """A one-page figure: theta_h and theta_d slices, polar lobes in the plane of incidence at
    several incidence angles, and spheres rendered under two environments (tone-mapped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if hasattr(brdf, "in_space"):  # slices and spheres in linear sRGB, the maps' space
        brdf = brdf.in_space("linear-sRGB")
    fig, ax = plt.subplots(2, 3, figsize=(13, 8))
    th = np.radians(np.linspace(0, 89.5, 180))
    for td_deg in (5, 30, 60):
        wi, wo = half_diff_to_io(th, np.radians(td_deg), np.pi / 2)
        rho = brdf.eval(wi, wo)
        ax[0, 0].semilogy(np.degrees(th), np.clip(rho[:, 1], 1e-4, None), label=f"θd={td_deg}°")
    ax[0, 0].set(xlabel="θh (deg)", ylabel="ρ green (1/sr)", title="θh slices (φd = 90°)")
    ax[0, 0].legend()
    td = np.radians(np.linspace(0, 89.5, 180))
    for th_deg in (0, 10, 30):
        wi, wo = half_diff_to_io(np.radians(th_deg), td, np.pi / 2)
        rho = brdf.eval(wi, wo)
        ax[0, 1].semilogy(np.degrees(td), np.clip(rho[:, 1], 1e-4, None), label=f"θh={th_deg}°")
    ax[0, 1].set(xlabel="θd (deg)", ylabel="ρ green (1/sr)", title="θd slices (φd = 90°)")
    ax[0, 1].legend()
    polar = fig.add_subplot(2, 3, 3, projection="polar")
    ax[0, 2].remove()
    ang = np.radians(np.linspace(-89, 89, 357))
    for inc in (0, 30, 60):
        wi = from_spherical(np.radians(inc), np.pi)
        wo = from_spherical(np.abs(ang), np.where(ang >= 0, 0.0, np.pi))
        rho = brdf.eval(np.broadcast_to(wi, wo.shape), wo)[:, 1] * np.cos(ang)
        polar.plot(ang, np.clip(rho, 0, None), label=f"θi={inc}°")
    polar.set_thetamin(-90)
    polar.set_thetamax(90)
    polar.set_theta_zero_location("N")
    polar.set_title("lobes ρ cos θo, plane of incidence")
    polar.legend(loc="lower right", fontsize=7)
    normals = render_sphere_normals(size)
    for k, name in enumerate(("studio", "sunset")):
        img = render(brdf, normals, make_environment(name, height=32, seed=0))
        ax[1, k].imshow(_tonemap(img))
        ax[1, k].set(title=f"sphere under {name!r} (linear sRGB)", xticks=[], yticks=[])
    ax[1, 2].axis("off")
    fig.suptitle(f"{title} (rho in 1/sr, linear sRGB)" if title else "rho in 1/sr, linear sRGB")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _tonemap(img: np.ndarray) -> np.ndarray:
    x = np.clip(img, 0.0, None)
    x = x / (1.0 + x)
    return np.clip(np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055), 0, 1)


def convergence_plot(history, path: Path) -> None:
    """The objective of a spatially varying fit per alternation (log scale), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3), dpi=100)
    ax.semilogy(np.arange(1, len(history) + 1), history, "o-")
    ax.set_xlabel("alternation (weights | materials)")
    ax.set_ylabel("objective")
    ax.set_title("spatially varying fit")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


__all__ = ["convergence_plot", "plot_brdf"]
