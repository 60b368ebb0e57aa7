"""USD (`usd-core`), ASCII ``.usda``: a unit sphere bound to one material with two networks,
``outputs:surface`` -> a UsdPreviewSurface (every USD renderer) and ``outputs:mtlx:surface``
-> the MaterialX OpenPBR node ``ND_open_pbr_surface_surfaceshader`` with the inputs of
`rig.exporters.mtlx.openpbr_inputs` (renderers with MaterialX support pick it by render
context). Colour inputs carry ``colorSpace = "lin_rec709"``. UsdPreviewSurface takes
diffuseColor = base_color, metallic, roughness, ior, clearcoat, clearcoatRoughness
(useSpecularWorkflow 0); it has no specular weight (dropped there, kept in the OpenPBR node)."""

from __future__ import annotations

from reconstruct.principled import Principled
from rig.exporters.material import MTLX_COLOUR_SPACE, base_color_of
from rig.exporters.mtlx import openpbr_inputs


def preview_inputs(material: Principled) -> dict:
    """UsdPreviewSurface input name -> value for ``material``."""
    return {
        "diffuseColor": tuple(float(c) for c in base_color_of(material)),
        "metallic": float(material.base_metalness),
        "roughness": float(material.specular_roughness),
        "ior": float(material.specular_ior),
        "clearcoat": float(material.coat_weight),
        "clearcoatRoughness": float(material.coat_roughness),
        "useSpecularWorkflow": 0,
    }


def usd_stage(material: Principled, name: str):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdGeom.Xform.Define(stage, "/rig")
    stage.SetDefaultPrim(root.GetPrim())
    sphere = UsdGeom.Sphere.Define(stage, "/rig/sphere")
    sphere.CreateRadiusAttr(1.0)
    mat = UsdShade.Material.Define(stage, f"/rig/Looks/{name}")

    def set_input(shader, key, value):
        if isinstance(value, tuple):
            inp = shader.CreateInput(key, Sdf.ValueTypeNames.Color3f)
            inp.Set(Gf.Vec3f(*value))
            inp.GetAttr().SetColorSpace(MTLX_COLOUR_SPACE)
        elif isinstance(value, int):
            shader.CreateInput(key, Sdf.ValueTypeNames.Int).Set(value)
        else:
            shader.CreateInput(key, Sdf.ValueTypeNames.Float).Set(float(value))

    preview = UsdShade.Shader.Define(stage, f"/rig/Looks/{name}/PreviewSurface")
    preview.CreateIdAttr("UsdPreviewSurface")
    for key, value in preview_inputs(material).items():
        set_input(preview, key, value)
    mat.CreateSurfaceOutput().ConnectToSource(
        preview.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    )
    openpbr = UsdShade.Shader.Define(stage, f"/rig/Looks/{name}/OpenPBR")
    openpbr.CreateIdAttr("ND_open_pbr_surface_surfaceshader")
    for key, kind, value in openpbr_inputs(material):
        set_input(openpbr, key, tuple(float(v) for v in value) if kind == "color3" else value)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(
        openpbr.CreateOutput("out", Sdf.ValueTypeNames.Token)
    )
    UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(mat)
    return stage


def usd_bytes(material: Principled, name: str, suffix: str = ".usda") -> bytes:
    stage = usd_stage(material, name)  # keep the stage alive while its layer is exported
    return stage.GetRootLayer().ExportToString().encode("utf-8")


__all__ = ["preview_inputs", "usd_bytes", "usd_stage"]
