"""pbrt-v4 scene snippet: named materials and a unit sphere that uses them.

The dielectric base is ``coateddiffuse`` (reflectance = base_color under a GGX dielectric
interface of eta = specular_ior) or ``diffuse`` when specular_weight is 0; the conductor is
``conductor`` with ``reflectance`` = base_color (pbrt fits eta and k to it); a metalness
strictly between 0 and 1 is pbrt's ``mix`` of the two (the metal with probability
``amount`` = base_metalness). Roughness is given as GGX alpha = specular_roughness^2 with
``remaproughness false``. pbrt's layered material is a stochastic simulation of the layers,
not our closed form, and pbrt has no separate specular weight or coat here: both are dropped
(the coat is not written). pbrt-v4's ``measured`` material reads RGL ``.bsdf`` files, which rig
does not write."""

from __future__ import annotations

from reconstruct.principled import Principled
from rig.exporters.material import base_color_of


def _rgb(values) -> str:
    return "[ " + " ".join(repr(float(v)) for v in values) + " ]"


def pbrt_materials(material: Principled, name: str) -> list[tuple[str, str, dict]]:
    """[(material name, pbrt type, {parameter declaration: value text})] in write order."""
    colour = _rgb(base_color_of(material))
    alpha = repr(float(material.specular_roughness) ** 2)
    m = material.base_metalness
    out = []
    if m < 1.0:
        if material.specular_weight > 0:
            out.append(
                (
                    f"{name}_dielectric",
                    "coateddiffuse",
                    {
                        "rgb reflectance": colour,
                        "float roughness": f"[ {alpha} ]",
                        "float eta": f"[ {material.specular_ior!r} ]",
                        "bool remaproughness": "false",
                    },
                )
            )
        else:
            out.append((f"{name}_dielectric", "diffuse", {"rgb reflectance": colour}))
    if m > 0.0:
        out.append(
            (
                f"{name}_metal",
                "conductor",
                {
                    "rgb reflectance": colour,
                    "float roughness": f"[ {alpha} ]",
                    "bool remaproughness": "false",
                },
            )
        )
    if 0.0 < m < 1.0:
        out.append(
            (
                name,
                "mix",
                {
                    "string materials": f'[ "{name}_dielectric" "{name}_metal" ]',
                    "float amount": f"[ {m!r} ]",
                },
            )
        )
    return out


def pbrt_bytes(material: Principled, name: str, suffix: str = ".pbrt") -> bytes:
    lines = [
        "# rig brdf export: principled projection (reconstruct.principled), colours linear sRGB",
        'ColorSpace "srgb"',
    ]
    mats = pbrt_materials(material, name)
    for mname, kind, params in mats:
        lines.append(f'MakeNamedMaterial "{mname}"')
        lines.append(f'    "string type" [ "{kind}" ]')
        lines += [f'    "{decl}" {value}' for decl, value in params.items()]
    lines += [
        "AttributeBegin",
        f'    NamedMaterial "{mats[-1][0]}"',
        '    Shape "sphere" "float radius" [ 1 ]',
        "AttributeEnd",
        "",
    ]
    return "\n".join(lines).encode("utf-8")


__all__ = ["pbrt_bytes", "pbrt_materials"]
