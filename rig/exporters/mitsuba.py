"""Mitsuba 3 XML scene snippet: a ``principled`` BSDF (id = the material's name) and a unit
sphere that uses it; no emitter, sensor or integrator (include or paste it into a scene).

Mitsuba's principled is Burley's (Disney 2012/2015) model, not ours: its parameters are fitted
to our material in Mitsuba's own model (`reconstruct.principled.project_mitsuba`: least squares
on sphere renders under `FIT_ENVIRONMENTS`, which are not the report's novel environments, from
the direct mapping `mitsuba_start`), and the remaining render difference is written in the
snippet's comment. A conductor (metallic 1: Schlick with
F0 = base_color, GGX, separable Smith) is the same BRDF in both, so its fit is exact; the
dielectric base differs by Burley's diffuse (with retro-reflection) where ours is Lambertian,
and the coat by Mitsuba's GTR1 clearcoat (docs/benchmarks.md gives the measured differences).
Written: base_color, metallic, roughness, eta, spec_tint 0, clearcoat, clearcoat_gloss."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from reconstruct.principled import MitsubaPrincipled, Principled, project_mitsuba

#: environments (sim.environments presets) and their height for the fit in Mitsuba's model
FIT_ENVIRONMENTS = ("studio", "overcast")
FIT_ENV_HEIGHT = 16


def principled_params(material: Principled) -> tuple[dict, float]:
    """(Mitsuba principled parameters: name -> float or RGB 3-tuple, the relative RMSE of their
    sphere renders against ``material``'s under `FIT_ENVIRONMENTS`). The base colour is the
    fitted one (a texture would replace it)."""
    from sim.environments import make_environment

    envs = {k: make_environment(k, height=FIT_ENV_HEIGHT, seed=0) for k in FIT_ENVIRONMENTS}
    fitted, err = project_mitsuba(material, envs)
    return _params(fitted), err


def _params(m: MitsubaPrincipled) -> dict:
    return {
        "base_color": tuple(float(c) for c in m.base_color),
        "metallic": float(m.metallic),
        "roughness": float(m.roughness),
        "eta": float(m.eta),
        "spec_tint": 0.0,
        "clearcoat": float(m.clearcoat),
        "clearcoat_gloss": float(m.clearcoat_gloss),
    }


def mitsuba_bytes(material: Principled, name: str, suffix: str = ".xml") -> bytes:
    params, err = principled_params(material)
    scene = ET.Element("scene", version="3.0.0")
    scene.append(
        ET.Comment(
            f" rig brdf export: principled projection (reconstruct.principled) "
            f"in Mitsuba's principled model, relative RMSE of sphere renders against it "
            f"{err:.2%} ({', '.join(FIT_ENVIRONMENTS)}); colours linear sRGB "
        )
    )
    bsdf = ET.SubElement(scene, "bsdf", type="principled", id=name)
    for key, value in params.items():
        if isinstance(value, tuple):
            ET.SubElement(bsdf, "rgb", name=key, value=", ".join(repr(v) for v in value))
        else:
            ET.SubElement(bsdf, "float", name=key, value=repr(value))
    shape = ET.SubElement(scene, "shape", type="sphere", id=f"{name}_sphere")
    ET.SubElement(shape, "ref", id=name)
    ET.indent(scene)
    return ET.tostring(scene, encoding="utf-8", xml_declaration=True) + b"\n"


__all__ = ["mitsuba_bytes", "principled_params"]
