"""Writers of a `reconstruct.principled.Principled` material in the formats renderers read.

One module per format, each a pure ``material -> bytes`` function plus the file write, so
each heavy library (MaterialX, pygltflib, usd-core) is imported only by its own writer, and
`reconstruct` stays numpy/scipy (DESIGN.md section 1: file I/O at the edges). `FORMATS` maps
the names of `rig brdf export --format` to the writers; `merl` is the tabulated export of
`reconstruct.brdffile.export_merl` and takes the BRDF itself, not its principled fit.

Colour (the colour contract): materials come in linear sRGB (Rec.709 primaries, D65), the
space of glTF, UsdPreviewSurface, Mitsuba's and pbrt's RGB values; the MaterialX document
declares it (``colorspace="lin_rec709"``). Spatially varying albedo: each writer has one place
that writes ``base_color`` (`base_color_of`); the Mitsuba and glTF writers take an albedo texture
(`rig.exporters.texture.AlbedoTexture`) that replaces it (Mitsuba: a ``bitmap`` EXR beside the
scene, `texture_file_for`; glTF: a baseColorTexture PNG inside the file); the other formats
write the constant.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

from capture.exr import write_exr
from capture.session import write_atomic
from reconstruct.principled import Principled
from rig.errors import ConfigError
from rig.exporters import gltf, mitsuba, mtlx, pbrt, usd
from rig.exporters.material import DEFAULT_NAME, MTLX_COLOUR_SPACE, base_color_of


def _writers() -> dict[str, tuple[Callable[[Principled, str, str], bytes], tuple[str, ...]]]:
    return {
        "mtlx": (mtlx.mtlx_bytes, (".mtlx",)),
        "gltf": (gltf.gltf_bytes, (".gltf", ".glb")),
        "usd": (usd.usd_bytes, (".usda",)),
        "mitsuba": (mitsuba.mitsuba_bytes, (".xml",)),
        "pbrt": (pbrt.pbrt_bytes, (".pbrt",)),
    }


FORMATS = ("mtlx", "gltf", "usd", "mitsuba", "pbrt", "merl")
#: the formats whose writer takes an albedo texture
TEXTURE_FORMATS = ("gltf", "mitsuba")


def texture_file_for(path: Path) -> Path:
    """The EXR albedo texture the Mitsuba scene ``path`` references (beside it)."""
    return path.with_name(f"{path.stem}.albedo.exr")


def write_material(
    material: Principled, fmt: str, path: str | Path, *, name: str = DEFAULT_NAME, texture=None
) -> Path:
    """Write ``material`` to ``path`` in format ``fmt`` (atomic: temporary name, rename), with
    the albedo ``texture`` (`AlbedoTexture`) as its base colour in the `TEXTURE_FORMATS`."""
    path = Path(path)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,63}", name):
        raise ConfigError(
            f"export: material name {name!r} is not allowed; use 1-64 letters, digits or '_', "
            "not starting with a digit (MaterialX and USD names)"
        )
    writers = _writers()
    if fmt not in writers:
        raise ConfigError(
            f"export: format {fmt!r} is not a principled format; valid: {', '.join(writers)}"
        )
    write, suffixes = writers[fmt]
    if path.suffix not in suffixes:
        raise ConfigError(
            f"export: {path} has suffix {path.suffix!r}; format {fmt} writes {', '.join(suffixes)}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {}
    if texture is not None and fmt in TEXTURE_FORMATS:
        extra["texture"] = texture
        if fmt == "mitsuba":
            tex_path = texture_file_for(path)
            write_exr(tex_path, texture.albedo, {"rig:space": json.dumps("linear-sRGB")})
            extra["texture_file"] = tex_path.name
    data = write(material, name, path.suffix, **extra)
    write_atomic(path, data)
    return path


__all__ = [
    "DEFAULT_NAME",
    "FORMATS",
    "MTLX_COLOUR_SPACE",
    "TEXTURE_FORMATS",
    "base_color_of",
    "texture_file_for",
    "write_material",
]
