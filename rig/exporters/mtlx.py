"""MaterialX (`materialx` package): one ``open_pbr_surface`` node (OpenPBR Surface 1.1, in the
MaterialX standard library since 1.39) and a ``surfacematerial`` node, the document declaring
``colorspace="lin_rec709"``. The document is validated against the standard library before it
is written (`mtlx_document`); an invalid one is a FormatError with MaterialX's message."""

from __future__ import annotations

from reconstruct.principled import COAT_IOR, Principled
from rig.errors import FormatError
from rig.exporters.material import MTLX_COLOUR_SPACE, base_color_of


#: OpenPBR inputs written: (input name, MaterialX type, value of the material)
def openpbr_inputs(material: Principled) -> list[tuple[str, str, object]]:
    return [
        ("base_weight", "float", 1.0),
        ("base_color", "color3", base_color_of(material)),
        ("base_metalness", "float", material.base_metalness),
        ("specular_weight", "float", material.specular_weight),
        ("specular_color", "color3", material.specular_color),
        ("specular_roughness", "float", material.specular_roughness),
        ("specular_ior", "float", material.specular_ior),
        ("coat_weight", "float", material.coat_weight),
        ("coat_roughness", "float", material.coat_roughness),
        ("coat_ior", "float", COAT_IOR),
    ]


def standard_library():
    import MaterialX as mx

    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def mtlx_document(material: Principled, name: str):
    """The validated MaterialX document (with the standard library as its data library)."""
    import MaterialX as mx

    doc = mx.createDocument()
    doc.setDataLibrary(standard_library())
    doc.setColorSpace(MTLX_COLOUR_SPACE)
    shader = doc.addNode("open_pbr_surface", f"{name}_shader", "surfaceshader")
    for key, kind, value in openpbr_inputs(material):
        # 9 significant digits (MaterialX's own writer keeps 6): float32 values round-trip
        values = value if kind == "color3" else (value,)
        shader.addInput(key, kind).setValueString(", ".join(f"{float(v):.9g}" for v in values))
    mat = doc.addMaterialNode(name, shader)
    mat.setDocString("principled projection of a rig BRDF (reconstruct.principled)")
    ok, message = doc.validate()
    if not ok:
        raise FormatError(f"MaterialX: the exported document does not validate: {message}")
    return doc


def mtlx_bytes(material: Principled, name: str, suffix: str = ".mtlx") -> bytes:
    import MaterialX as mx

    opts = mx.XmlWriteOptions()
    opts.writeXIncludeEnable = False
    return mx.writeToXmlString(mtlx_document(material, name), opts).encode("utf-8")


__all__ = ["mtlx_bytes", "mtlx_document", "openpbr_inputs", "standard_library"]
