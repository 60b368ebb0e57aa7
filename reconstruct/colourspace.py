"""The colour contract (DESIGN.md section 2): named linear RGB spaces and the matrices between them.

Every linear RGB quantity rig writes (processed frames, environment maps, BRDF files) names its
space. Two quantities are compared or fitted against each other only in the same space; a
conversion is the 3 x 3 matrix of colour-science's ``matrix_RGB_to_RGB`` (Bradford chromatic
adaptation, the same transform `capture.colour` uses from camera RGB), never a per-channel
scale fitted against the answer.

Names (``SPACES``): ``ACEScg`` (AP1 primaries, ACES white ~D60) and ``linear-sRGB`` (Rec.709
primaries, D65 white, no transfer function; MERL ``.binary``, glTF and UsdPreviewSurface use it).
``sRGB`` is read as ``linear-sRGB`` (the name `capture` and `rig process --space` use for it).
BRDF values are in 1/sr, radiance in the unit of the frames (``UNITS``).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from rig.errors import ConfigError

SPACES = ("ACEScg", "linear-sRGB")
ALIASES = {"sRGB": "linear-sRGB", "linear-srgb": "linear-sRGB", "Rec.709": "linear-sRGB"}
_COLOUR_NAMES = {"ACEScg": "ACEScg", "linear-sRGB": "sRGB"}
BRDF_UNITS = "1/sr"


def canonical_space(name: str, *, who: str = "colour space") -> str:
    """The contract's name for ``name`` (an alias such as "sRGB" -> "linear-sRGB")."""
    space = ALIASES.get(str(name), str(name))
    if space not in SPACES:
        raise ConfigError(
            f"{who}: {name!r} is not a known linear RGB space; allowed: {', '.join(SPACES)} "
            f"(or {', '.join(ALIASES)})"
        )
    return space


@cache
def _matrix(src: str, dst: str) -> np.ndarray:
    import colour

    m = colour.matrix_RGB_to_RGB(
        colour.RGB_COLOURSPACES[_COLOUR_NAMES[src]],
        colour.RGB_COLOURSPACES[_COLOUR_NAMES[dst]],
        chromatic_adaptation_transform="Bradford",
    )
    m = np.asarray(m, dtype=float)
    m.setflags(write=False)
    return m


def rgb_matrix(src: str, dst: str) -> np.ndarray:
    """(3, 3) matrix M with rgb_dst = M @ rgb_src (identity when the spaces are the same)."""
    s, d = canonical_space(src), canonical_space(dst)
    return np.eye(3) if s == d else _matrix(s, d)


def convert_rgb(values: np.ndarray, src: str, dst: str) -> np.ndarray:
    """Linear RGB values (..., 3) from space ``src`` to ``dst``; a grey (..., 1) is unchanged
    (white maps to white under Bradford adaptation)."""
    v = np.asarray(values, dtype=float)
    if v.shape[-1] == 1:
        return v.copy()
    if v.shape[-1] != 3:
        raise ConfigError(f"colour conversion: values of shape {v.shape}; expected (..., 3)")
    return v @ rgb_matrix(src, dst).T


__all__ = ["ALIASES", "BRDF_UNITS", "SPACES", "canonical_space", "convert_rgb", "rgb_matrix"]
