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
Written: base_color, metallic, roughness, eta, spec_tint 0, clearcoat, clearcoat_gloss.

With an albedo texture (`rig.exporters.texture`) base_color is a ``bitmap`` of the EXR beside the
scene (`rig.exporters.texture_file_for`), and the sphere's ``to_world`` turns Mitsuba's sphere
parametrisation (z up) into the texture's (`reconstruct.sphere_texture`: +Y up). Mitsuba's
``blendbsdf`` takes a texture ``weight`` (checked on mitsuba 3.9), but a blend of the K >= 2
materials is not written: the scene has the pixel-average material with the albedo texture."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from reconstruct.principled import MitsubaPrincipled, Principled, project_mitsuba
from reconstruct.sphere_texture import MITSUBA_SPHERE_TO_OBJECT
from sim.environments import make_environment

#: environments (sim.environments presets) and their height for the fit in Mitsuba's model
FIT_ENVIRONMENTS = ("studio", "overcast")
FIT_ENV_HEIGHT = 16


def principled_params(material: Principled) -> tuple[dict, float]:
    """(Mitsuba principled parameters: name -> float or RGB 3-tuple, the relative RMSE of their
    sphere renders against ``material``'s under `FIT_ENVIRONMENTS`). The base colour is the
    fitted one (a texture would replace it)."""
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


def _texture_element(parent, key: str, filename: str) -> None:
    tex = ET.SubElement(parent, "texture", type="bitmap", name=key)
    ET.SubElement(tex, "string", name="filename", value=filename)


def mitsuba_bytes(
    material: Principled, name: str, suffix: str = ".xml", texture=None, texture_file: str = ""
) -> bytes:
    """The scene snippet; ``texture`` (`AlbedoTexture`): base_color is the bitmap
    ``texture_file`` names (the EXR `rig.exporters.write_material` writes beside the scene)."""
    params, err = principled_params(material)
    scene = ET.Element("scene", version="3.0.0")
    scene.append(
        ET.Comment(
            f" rig brdf export: principled projection (reconstruct.principled) "
            f"in Mitsuba's principled model, relative RMSE of sphere renders against it "
            f"{err:.2%} ({', '.join(FIT_ENVIRONMENTS)}); colours linear sRGB "
        )
    )
    if texture is not None:
        scene.append(ET.Comment(f" base_color: {texture.source} "))
    bsdf = ET.SubElement(scene, "bsdf", type="principled", id=name)
    for key, value in params.items():
        if key == "base_color" and texture is not None:
            _texture_element(bsdf, key, texture_file)
        elif isinstance(value, tuple):
            ET.SubElement(bsdf, "rgb", name=key, value=", ".join(repr(v) for v in value))
        else:
            ET.SubElement(bsdf, "float", name=key, value=repr(value))
    shape = ET.SubElement(scene, "shape", type="sphere", id=f"{name}_sphere")
    if texture is not None:
        to_world = ET.SubElement(shape, "transform", name="to_world")
        m = np.eye(4)
        m[:3, :3] = MITSUBA_SPHERE_TO_OBJECT
        ET.SubElement(to_world, "matrix", value=" ".join(f"{v:g}" for v in m.ravel()))
    ET.SubElement(shape, "ref", id=name)
    ET.indent(scene)
    return ET.tostring(scene, encoding="utf-8", xml_declaration=True) + b"\n"


__all__ = ["mitsuba_bytes", "principled_params"]
