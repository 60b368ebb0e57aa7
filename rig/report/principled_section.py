"""The report's principled-fit section: the measured BRDF projected onto the principled model
(`reconstruct.principled`), its parameters, its error over the hemisphere and under the
report's novel environments, and sphere renders of both side by side."""

from __future__ import annotations

import numpy as np

from reconstruct.coverage import recorded_theta_d_max
from reconstruct.frames import half_diff_to_io
from reconstruct.principled import project_principled, render_error, sphere_renders
from reconstruct.render import render, render_sphere_normals
from rig.errors import InputError
from rig.report.html import Figure, Section, figure_png, image_png
from rig.report.maps import REPORT_ENVIRONMENTS
from rig.report.maps import SPHERE_SIZE as REPORT_SPHERE_SIZE
from sim.environments import make_environment

#: sphere size (pixels) and environment height of the section's renders (the report's)
SPHERE_SIZE = REPORT_SPHERE_SIZE
ENV_HEIGHT = 32
TITLE = "Principled fit (export)"


def principled_section(
    brdf,
    numbers: dict,
    environments: dict | None = None,
    references: dict | None = None,
    size: int = SPHERE_SIZE,
) -> Section:
    """Section for ``brdf`` (any rig BRDF); ``environments`` {name: Environment} defaults to the
    report's maps. ``references`` {name: linear-sRGB sphere render of ``brdf`` at ``size`` px}
    (the report's, of the section on other lighting) saves rendering them again. Adds
    ``principled.*`` entries to ``numbers``."""
    if environments is None:
        environments = {
            k: make_environment(k, height=ENV_HEIGHT, seed=0) for k in REPORT_ENVIRONMENTS
        }
    # fit the region the measurement observed (beyond it the basis extrapolates, and the
    # principled model has its own physically grounded extrapolation)
    observed = recorded_theta_d_max(getattr(brdf, "settings", None) or {})
    try:
        fit = project_principled(brdf, theta_d_max_deg=observed)
    except InputError as exc:  # e.g. a BRDF that is zero everywhere: say so, keep the report
        return Section(TITLE, f"no principled fit: {exc}", status="missing")
    numbers["principled.hemisphere_rel_rmse"] = fit.hemisphere_rel_rmse
    rows = [(_param_label(k, fit.colour_space), _param_text(v))
            for k, v in fit.material.params().items()]  # fmt: skip
    region = "the hemisphere" if observed is None else f"the observed θd < {observed:.0f}°"
    rows.append((f"relative RMSE of ρ cos θ over {region}, principled vs measured",
                 f"{fit.hemisphere_rel_rmse:.1%}"))  # fmt: skip
    figs = []
    if references is not None and set(references) >= set(environments):
        normals = render_sphere_normals(size)
        renders = {k: (references[k], render(fit.material, normals, env))
                   for k, env in environments.items()}  # fmt: skip
    else:
        renders = sphere_renders(brdf, fit.material, environments, size)
    for name, (ref, got) in renders.items():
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
                [("relative RMSE, principled vs measured", f"{err:.1%}")],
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


#: the principled parameters in words (OpenPBR names)
PARAM_LABELS = {
    "base_color": "base colour, R / G / B",
    "base_metalness": "metalness (0 dielectric, 1 metal)",
    "specular_weight": "specular weight",
    "specular_color": "specular colour, R / G / B",
    "specular_roughness": "specular roughness",
    "specular_ior": "specular index of refraction",
    "coat_weight": "clear-coat weight",
    "coat_roughness": "clear-coat roughness",
}


def _param_label(key: str, space: str) -> str:
    label = PARAM_LABELS.get(key, key.replace("_", " "))
    return f"{label} ({space})" if "colour" in label else label


def _param_text(value) -> str:
    """Parameters are fractions of 0..1 (the IOR ~1-3): three decimals say all they mean."""
    if isinstance(value, list | tuple):
        return " / ".join(f"{float(v):.3f}" for v in value)
    return f"{float(value):.3f}"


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
