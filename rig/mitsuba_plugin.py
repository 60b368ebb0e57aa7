"""rig's materials in Mitsuba 3: a Python BSDF plugin, ``rig_merl``, that renders a tabulated
MERL ``.binary`` (what `rig brdf export --format merl|mitsuba` writes) in any Mitsuba scene.

Usage::

    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    import rig.mitsuba_plugin
    rig.mitsuba_plugin.register()
    bsdf = mi.load_dict({"type": "rig_merl", "filename": "m.binary"})

Colour: Mitsuba's RGB variants work in linear sRGB / Rec.709, MERL's convention, and `rig brdf
export` converts a BRDF fitted in another space (ACEScg from a session) on the way out, so the
table needs no conversion here. Mitsuba has no built-in MERL plugin (NOTES.md). The lookup is
`reconstruct.merl.MerlBRDF`'s: trilinear in the table's index space by default, or the
reference's nearest bin with the property ``interpolation`` = ``"nearest"``, so Mitsuba and
``rig render`` evaluate the same numbers;
directions are importance-sampled from the cosine-weighted hemisphere (the emitter sampling of
Mitsuba's integrators carries glossy lobes under environment lighting). Works in the scalar
variants, where each call is one direction pair in plain Python.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from reconstruct.merl import INTERPOLATIONS, N_PHI_D, N_THETA_D, N_THETA_H, SCALES, read_merl
from rig.errors import RigError

PLUGIN_NAME = "rig_merl"
_HALF_PI = math.pi / 2


@lru_cache(maxsize=8)
def _table(filename: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-channel flat tables in 1/sr with no-data bins set to 0, and the flat valid mask."""
    t = read_merl(filename).table
    flat = np.where(t < 0, 0.0, t).reshape(3, -1) * SCALES[:, None]
    valid = np.all(t >= 0, axis=0).reshape(-1)
    return flat[0].copy(), flat[1].copy(), flat[2].copy(), valid


def _half_diff(wi, wo) -> tuple[float, float, float]:
    """(theta_h, theta_d, phi_d) of one local direction pair (pure Python, as reconstruct)."""
    hx, hy, hz = wi[0] + wo[0], wi[1] + wo[1], wi[2] + wo[2]
    n = math.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / n, hy / n, hz / n
    theta_h = math.acos(max(-1.0, min(1.0, hz)))
    phi_h = math.atan2(hy, hx)
    c, s = math.cos(-phi_h), math.sin(-phi_h)
    x1 = c * wi[0] - s * wi[1]
    y1 = s * wi[0] + c * wi[1]
    z1 = wi[2]
    c, s = math.cos(-theta_h), math.sin(-theta_h)
    x2 = c * x1 + s * z1
    z2 = -s * x1 + c * z1
    theta_d = math.acos(max(-1.0, min(1.0, z2)))
    return theta_h, theta_d, math.atan2(y1, x2)


def merl_lookup_index(wi: tuple[float, float, float], wo: tuple[float, float, float]) -> int:
    """Flat MERL bin index of one local direction pair (pure Python; the reference lookup)."""
    theta_h, theta_d, phi_d = _half_diff(wi, wo)
    ih = 0 if theta_h <= 0 else int(math.sqrt(theta_h / _HALF_PI) * N_THETA_H)
    idd = int(theta_d / _HALF_PI * N_THETA_D)
    if phi_d < 0:
        phi_d += math.pi
    ip = int(phi_d / math.pi * N_PHI_D)
    ih = min(max(ih, 0), N_THETA_H - 1)
    idd = min(max(idd, 0), N_THETA_D - 1)
    ip = min(max(ip, 0), N_PHI_D - 1)
    return ip + N_PHI_D * (idd + N_THETA_D * ih)


def _pair(u: float, n: int) -> tuple[int, float]:
    u = min(max(u, 0.0), n - 1.0)
    i0 = min(math.floor(u), n - 2)
    return i0, u - i0


def merl_trilinear_corners(
    wi: tuple[float, float, float], wo: tuple[float, float, float]
) -> list[tuple[int, float]]:
    """[(flat bin index, weight)] of the 8 corners of `reconstruct.merl.trilinear_corners`
    for one local direction pair (pure Python)."""
    theta_h, theta_d, phi_d = _half_diff(wi, wo)
    if phi_d < 0:
        phi_d += math.pi
    h0, fh = _pair(math.sqrt(max(theta_h, 0.0) / _HALF_PI) * N_THETA_H - 0.5, N_THETA_H)
    d0, fd = _pair(theta_d / _HALF_PI * N_THETA_D - 0.5, N_THETA_D)
    up = phi_d / math.pi * N_PHI_D - 0.5
    fl = math.floor(up)
    p0, fp = fl % N_PHI_D, up - fl
    out = []
    for ih, wh in ((h0, 1.0 - fh), (h0 + 1, fh)):
        for idd, wd in ((d0, 1.0 - fd), (d0 + 1, fd)):
            for ip, wp in ((p0, 1.0 - fp), ((p0 + 1) % N_PHI_D, fp)):
                out.append((ip + N_PHI_D * (idd + N_THETA_D * ih), wh * wd * wp))
    return out


def register() -> None:
    """Register ``rig_merl`` with Mitsuba's current variant (call after ``mi.set_variant``)."""
    try:
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - mitsuba is a test / optional dependency
        raise RigError(
            "mitsuba export: the `mitsuba` package is not installed (pip install mitsuba)"
        ) from exc

    class RigMerlBSDF(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            if "filename" not in props:
                raise RigError(
                    f"{PLUGIN_NAME}: the 'filename' property (a MERL .binary) is required"
                )
            self.filename = str(props["filename"])
            self.interpolation = (
                str(props["interpolation"]) if "interpolation" in props else INTERPOLATIONS[0]
            )
            if self.interpolation not in INTERPOLATIONS:
                raise RigError(
                    f"{PLUGIN_NAME}: interpolation {self.interpolation!r} is not known; valid: "
                    f"{', '.join(INTERPOLATIONS)}"
                )
            self.red, self.green, self.blue, self.valid = _table(self.filename)
            flags = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [flags]
            self.m_flags = flags

        def _value(self, wi, wo):
            if wi[2] <= 0.0 or wo[2] <= 0.0:
                return mi.Color3f(0.0)
            a, b = (wi[0], wi[1], wi[2]), (wo[0], wo[1], wo[2])
            c = wo[2]
            if self.interpolation == "nearest":
                k = merl_lookup_index(a, b)
                return mi.Color3f(
                    float(self.red[k]) * c, float(self.green[k]) * c, float(self.blue[k]) * c
                )
            r = g = bl = total = 0.0
            for k, w in merl_trilinear_corners(a, b):
                if w > 0.0 and self.valid[k]:
                    r += w * self.red[k]
                    g += w * self.green[k]
                    bl += w * self.blue[k]
                    total += w
            if total <= 0.0:
                return mi.Color3f(0.0)
            c = c / total
            return mi.Color3f(float(r * c), float(g * c), float(bl * c))

        def eval(self, ctx, si, wo, active=True):
            return self._value(si.wi, wo)

        def pdf(self, ctx, si, wo, active=True):
            if si.wi[2] <= 0.0 or wo[2] <= 0.0:
                return 0.0
            return mi.warp.square_to_cosine_hemisphere_pdf(wo)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._value(si.wi, wo), self.pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            bs = mi.BSDFSample3f()
            wo = mi.warp.square_to_cosine_hemisphere(sample2)
            bs.wo = wo
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            bs.eta = 1.0
            bs.sampled_type = +mi.BSDFFlags.GlossyReflection
            bs.sampled_component = 0
            if si.wi[2] <= 0.0 or bs.pdf <= 0.0:
                return bs, mi.Color3f(0.0)
            return bs, self._value(si.wi, wo) / bs.pdf

        def to_string(self):
            return f"RigMerlBSDF[filename={self.filename!r}]"

    mi.register_bsdf(PLUGIN_NAME, lambda props: RigMerlBSDF(props))


def mitsuba_scene_snippet(binary_path: str) -> str:
    """The XML of a ``rig_merl`` BSDF for a Mitsuba scene file."""
    return (
        f'<bsdf type="{PLUGIN_NAME}" id="rig_material">\n'
        f'    <string name="filename" value="{binary_path}"/>\n'
        "</bsdf>\n"
    )


__all__ = [
    "PLUGIN_NAME",
    "merl_lookup_index",
    "merl_trilinear_corners",
    "mitsuba_scene_snippet",
    "register",
]
