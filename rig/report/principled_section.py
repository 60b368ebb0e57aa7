"""The report's principled-fit section: the measured BRDF projected onto the principled model
(`reconstruct.principled`), its parameters, its error over the hemisphere and under the
report's novel environments, and sphere renders of both side by side."""

from __future__ import annotations

import numpy as np

from reconstruct.frames import half_diff_to_io
from reconstruct.principled import project_principled, render_error, sphere_renders
from rig.errors import InputError
from rig.pipeline.novel import NOVEL_ENVIRONMENTS
from rig.report.html import Figure, Section, figure_png, image_png
from sim.environments import make_environment

#: sphere size (pixels) and environment height of the section's renders
SPHERE_SIZE = 64
ENV_HEIGHT = 32
TITLE = "Principled fit (export)"


def principled_section(brdf, numbers: dict, environments: dict | None = None) -> Section:
    """Section for ``brdf`` (any rig BRDF); ``environments`` {name: Environment} defaults to the
    report's novel environments. Adds ``principled.*`` entries to ``numbers``."""
    if environments is None:
        environments = {
            k: make_environment(k, height=ENV_HEIGHT, seed=0) for k in NOVEL_ENVIRONMENTS
        }
    try:
        fit = project_principled(brdf)
    except InputError as exc:  # e.g. a BRDF that is zero everywhere: say so, keep the report
        return Section(TITLE, f"no principled fit: {exc}", status="missing")
    numbers["principled.hemisphere_rel_rmse"] = fit.hemisphere_rel_rmse
    rows = [
        (k, ", ".join(f"{x:.4g}" for x in v) if isinstance(v, list) else f"{v:.4g}")
        for k, v in fit.material.params().items()
    ]
    rows.append(("colour space", fit.colour_space))
    rows.append(("relative RMSE of rho cos over the hemisphere", f"{fit.hemisphere_rel_rmse:.2%}"))
    figs = []
    for name, (ref, got) in sphere_renders(brdf, fit.material, environments, SPHERE_SIZE).items():
        err = render_error(ref, got)
        numbers[f"principled.{name}.rel_rmse"] = err
        exposure = (
            0.9 / max(float(np.percentile(ref[ref > 0], 99)), 1e-12) if np.any(ref > 0) else None
        )
        figs.append(
            Figure(
                f"under '{name}'",
                image_png(np.concatenate([ref, got], axis=1), exposure=exposure),
                "measured (fitted BRDF) | principled",
                [("relative RMSE", f"{err:.2%}")],
            )
        )
    figs.append(
        Figure(
            "slices",
            _slices_png(brdf, fit.material),
            "rho (green) in the incidence plane: measured solid, principled dashed",
        )
    )
    worst = max(
        [fit.hemisphere_rel_rmse, *(numbers[f"principled.{k}.rel_rmse"] for k in environments)]
    )
    text = (
        "The fitted BRDF projected onto the principled model that `rig brdf export` writes "
        "(MaterialX OpenPBR, glTF, USD, Mitsuba, pbrt): what a renderer's principled "
        "material keeps of the measurement."
    )
    return Section(TITLE, text, figs, rows, "ok" if worst < 0.1 else "warn")


def _slices_png(brdf, material) -> bytes:
    """theta_h slices at three theta_d (phi_d = 90 deg) of both BRDFs, green channel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    th = np.radians(np.linspace(0, 89.5, 180))
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for k, td_deg in enumerate((5, 30, 60)):
        wi, wo = half_diff_to_io(th, np.radians(td_deg), np.pi / 2)
        colour = f"C{k}"
        for model, style in ((brdf, "-"), (material, "--")):
            rho = np.clip(model.eval(wi, wo)[:, 1], 1e-4, None)
            ax.semilogy(
                np.degrees(th),
                rho,
                style,
                color=colour,
                label=f"θd={td_deg}°" if style == "-" else None,
            )
    ax.set(xlabel="θh (deg)", ylabel="ρ green (1/sr)")
    ax.grid(alpha=0.3)
    ax.legend()
    return figure_png(fig)


__all__ = ["principled_section"]
