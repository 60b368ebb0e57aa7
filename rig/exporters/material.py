"""What every material writer shares: the colour space name of the exported colours, the default
material name and the base colour a writer writes."""

from __future__ import annotations

from reconstruct.principled import Principled

#: MaterialX's name for the colour space of every exported colour
MTLX_COLOUR_SPACE = "lin_rec709"
DEFAULT_NAME = "rig_material"


def base_color_of(material: Principled) -> tuple[float, float, float]:
    """The base colour a writer writes (the hook where a per-texel albedo map would go)."""
    return material.base_color


__all__ = ["DEFAULT_NAME", "MTLX_COLOUR_SPACE", "base_color_of"]
