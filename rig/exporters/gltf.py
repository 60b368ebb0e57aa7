"""glTF 2.0 (`pygltflib`): a UV sphere mesh (positions, normals, texture coordinates) carrying
the material, so the file opens in any glTF viewer. The material is the metallic-roughness
model with KHR_materials_ior, KHR_materials_specular and KHR_materials_clearcoat: the exact
model `reconstruct.principled` evaluates (its docstring), colours linear sRGB (glTF's space).
``.glb`` is the binary container; ``.gltf`` embeds the buffer as a base64 data URI.

With an albedo texture (`rig.exporters.texture`) the material's baseColorTexture is its PNG
(8-bit sRGB-encoded, alpha 0 on texels no view saw; alphaMode stays OPAQUE, so alpha is only the
mask) in the same buffer, baseColorFactor 1; the sphere's TEXCOORD_0 is the texture's
parametrisation (`reconstruct.sphere_texture`)."""

from __future__ import annotations

import base64

import numpy as np

from reconstruct.principled import Principled
from rig.exporters.material import base_color_of
from rig.exporters.texture import texture_png

#: sphere tessellation: rings (latitude) x segments (longitude)
RINGS, SEGMENTS = 32, 64
EXTENSIONS = ("KHR_materials_ior", "KHR_materials_specular", "KHR_materials_clearcoat")


def uv_sphere(rings: int = RINGS, segments: int = SEGMENTS):
    """(positions (V, 3) float32 on the unit sphere, texcoords (V, 2) float32, triangle
    indices (T*3,) uint16), +Y up, counter-clockwise seen from outside (glTF's front face)."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2 * np.pi, segments + 1)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(T) * np.sin(P), np.cos(T), np.sin(T) * np.cos(P)], axis=-1)
    uv = np.stack([P / (2 * np.pi), T / np.pi], axis=-1)
    idx = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * (segments + 1) + j, (i + 1) * (segments + 1) + j
            if i > 0:
                idx += [a, b, a + 1]
            if i < rings - 1:
                idx += [a + 1, b, b + 1]
    return (
        pos.reshape(-1, 3).astype(np.float32),
        uv.reshape(-1, 2).astype(np.float32),
        np.asarray(idx, dtype=np.uint16),
    )


def material_dict(material: Principled) -> dict:
    """The glTF material's values: pbrMetallicRoughness plus the three extensions."""
    return {
        "baseColorFactor": [*(float(c) for c in base_color_of(material)), 1.0],
        "metallicFactor": float(material.base_metalness),
        "roughnessFactor": float(material.specular_roughness),
        "extensions": {
            "KHR_materials_ior": {"ior": float(material.specular_ior)},
            "KHR_materials_specular": {
                "specularFactor": float(material.specular_weight),
                "specularColorFactor": [float(c) for c in material.specular_color],
            },
            "KHR_materials_clearcoat": {
                "clearcoatFactor": float(material.coat_weight),
                "clearcoatRoughnessFactor": float(material.coat_roughness),
            },
        },
    }


def gltf_bytes(material: Principled, name: str, suffix: str = ".glb", texture=None) -> bytes:
    """The glTF document; ``texture`` (`AlbedoTexture`): the baseColorTexture."""
    import pygltflib as g

    pos, uv, idx = uv_sphere()
    blobs = [pos.tobytes(), pos.tobytes(), uv.tobytes(), idx.tobytes()]  # normals = positions
    if texture is not None:
        idx_bytes = blobs[3] + b"\0" * (-len(blobs[3]) % 4)  # keep the PNG 4-byte aligned
        blobs = [*blobs[:3], idx_bytes, texture_png(texture)]
    offsets = np.cumsum([0, *(len(b) for b in blobs)])
    blob = b"".join(blobs)
    views = [
        g.BufferView(
            buffer=0,
            byteOffset=int(offsets[k]),
            byteLength=len(idx.tobytes()) if k == 3 else len(blobs[k]),
            target=g.ELEMENT_ARRAY_BUFFER if k == 3 else g.ARRAY_BUFFER,
        )
        for k in range(4)
    ]
    if texture is not None:  # the PNG's view has no target (glTF: images are not vertex data)
        views.append(g.BufferView(buffer=0, byteOffset=int(offsets[4]), byteLength=len(blobs[4])))
    accessors = [
        g.Accessor(
            bufferView=0,
            componentType=g.FLOAT,
            count=len(pos),
            type=g.VEC3,
            min=pos.min(0).tolist(),
            max=pos.max(0).tolist(),
        ),
        g.Accessor(bufferView=1, componentType=g.FLOAT, count=len(pos), type=g.VEC3),
        g.Accessor(bufferView=2, componentType=g.FLOAT, count=len(uv), type=g.VEC2),
        g.Accessor(bufferView=3, componentType=g.UNSIGNED_SHORT, count=len(idx), type=g.SCALAR),
    ]
    values = material_dict(material)
    pbr = g.PbrMetallicRoughness(
        baseColorFactor=values["baseColorFactor"],
        metallicFactor=values["metallicFactor"],
        roughnessFactor=values["roughnessFactor"],
    )
    textures = {}
    if texture is not None:
        # u wraps round the sphere; v ends at the poles
        sampler = g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR, wrapS=g.REPEAT)
        sampler.wrapT = g.CLAMP_TO_EDGE
        pbr.baseColorFactor = [1.0, 1.0, 1.0, 1.0]
        pbr.baseColorTexture = g.TextureInfo(index=0, texCoord=0)
        textures = {
            "images": [g.Image(bufferView=4, mimeType="image/png", name=f"{name}_albedo")],
            "samplers": [sampler],
            "textures": [g.Texture(source=0, sampler=0)],
        }
    mat = g.Material(name=name, pbrMetallicRoughness=pbr, extensions=values["extensions"])
    prim = g.Primitive(
        attributes=g.Attributes(POSITION=0, NORMAL=1, TEXCOORD_0=2), indices=3, material=0
    )
    doc = g.GLTF2(
        asset=g.Asset(generator="rig brdf export", version="2.0"),
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name=f"{name}_sphere")],
        meshes=[g.Mesh(primitives=[prim], name=f"{name}_sphere")],
        materials=[mat],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
        extensionsUsed=list(EXTENSIONS),
        **textures,
    )
    if suffix == ".glb":
        doc.set_binary_blob(blob)
        return b"".join(doc.save_to_bytes())
    doc.buffers[0].uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    return doc.gltf_to_json().encode("utf-8")


__all__ = ["EXTENSIONS", "gltf_bytes", "material_dict", "uv_sphere"]
