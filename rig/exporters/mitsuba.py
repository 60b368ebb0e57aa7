"""Mitsuba 3 XML scene snippet: a ``principled`` BSDF (id = the material's name) and a unit
sphere that uses it; no emitter, sensor or integrator (include or paste it into a scene).

Mitsuba's principled is Burley's (Disney 2012/2015) model; the mapping (`principled_params`):
base_color, metallic = base_metalness, roughness = specular_roughness (alpha = roughness^2 in
both), eta from the dielectric's effective normal-incidence reflectance specular_weight * f0
(Mitsuba has no specular weight; exact for specular_weight = 1), spec_tint 0, clearcoat =
coat_weight, clearcoat_gloss so that its GTR1 alpha (lerp(0.1, 0.001, gloss)) equals
coat_roughness^2. The conductor (metallic = 1: Schlick with F0 = base_color, GGX, separable
Smith) is the same BRDF; the dielectric base differs by Mitsuba's diffuse (Burley's, with
retro-reflection, for our Lambertian weighted by 1 - specular_weight max(F)) and its clearcoat
lobe (GTR1, 0.25 weight): docs/formats.md gives the measured difference."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from reconstruct.principled import Principled, ior_from_f0, schlick_f0


def principled_params(material: Principled) -> dict:
    """Mitsuba principled parameters (name -> float or RGB 3-tuple) for ``material``."""
    from rig.exporters import base_color_of

    f0 = material.specular_weight * schlick_f0(material.specular_ior)
    alpha_c = material.coat_roughness**2
    return {
        "base_color": tuple(float(c) for c in base_color_of(material)),
        "metallic": float(material.base_metalness),
        "roughness": float(material.specular_roughness),
        "eta": max(ior_from_f0(f0), 1.001),  # Mitsuba refuses eta = 1
        "spec_tint": 0.0,
        "clearcoat": float(material.coat_weight),
        "clearcoat_gloss": float(np.clip((0.1 - alpha_c) / 0.099, 0.0, 1.0)),
    }


def mitsuba_bytes(material: Principled, name: str, suffix: str = ".xml") -> bytes:
    scene = ET.Element("scene", version="3.0.0")
    scene.append(
        ET.Comment(
            " rig brdf export: principled projection (reconstruct.principled), colours linear sRGB "
        )
    )
    bsdf = ET.SubElement(scene, "bsdf", type="principled", id=name)
    for key, value in principled_params(material).items():
        if isinstance(value, tuple):
            ET.SubElement(bsdf, "rgb", name=key, value=", ".join(repr(v) for v in value))
        else:
            ET.SubElement(bsdf, "float", name=key, value=repr(value))
    shape = ET.SubElement(scene, "shape", type="sphere", id=f"{name}_sphere")
    ET.SubElement(shape, "ref", id=name)
    ET.indent(scene)
    return ET.tostring(scene, encoding="utf-8", xml_declaration=True) + b"\n"


__all__ = ["mitsuba_bytes", "principled_params"]
