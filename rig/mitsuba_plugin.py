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
table needs no conversion here. Mitsuba has no built-in MERL plugin (NOTES.md). The lookup is the reference's nearest bin
(`reconstruct.merl.bin_indices`), so Mitsuba and ``rig render`` evaluate the same numbers;
directions are importance-sampled from the cosine-weighted hemisphere (the emitter sampling of
Mitsuba's integrators carries glossy lobes under environment lighting). Works in the scalar
variants, where each call is one direction pair in plain Python.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from reconstruct.merl import N_PHI_D, N_THETA_D, N_THETA_H, SCALES, read_merl
from rig.errors import RigError

PLUGIN_NAME = "rig_merl"
_HALF_PI = math.pi / 2


@lru_cache(maxsize=8)
def _table(filename: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-channel flat tables in 1/sr with no-data bins set to 0."""
    t = read_merl(filename).table
    flat = np.where(t < 0, 0.0, t).reshape(3, -1) * SCALES[:, None]
    return flat[0].copy(), flat[1].copy(), flat[2].copy()


def merl_lookup_index(wi: tuple[float, float, float], wo: tuple[float, float, float]) -> int:
    """Flat MERL bin index of one local direction pair (pure Python; the reference lookup)."""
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
    phi_d = math.atan2(y1, x2)
    ih = 0 if theta_h <= 0 else int(math.sqrt(theta_h / _HALF_PI) * N_THETA_H)
    idd = int(theta_d / _HALF_PI * N_THETA_D)
    if phi_d < 0:
        phi_d += math.pi
    ip = int(phi_d / math.pi * N_PHI_D)
    ih = min(max(ih, 0), N_THETA_H - 1)
    idd = min(max(idd, 0), N_THETA_D - 1)
    ip = min(max(ip, 0), N_PHI_D - 1)
    return ip + N_PHI_D * (idd + N_THETA_D * ih)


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
            self.red, self.green, self.blue = _table(self.filename)
            flags = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide
            self.m_components = [flags]
            self.m_flags = flags

        def _value(self, wi, wo):
            if wi[2] <= 0.0 or wo[2] <= 0.0:
                return mi.Color3f(0.0)
            k = merl_lookup_index((wi[0], wi[1], wi[2]), (wo[0], wo[1], wo[2]))
            c = wo[2]
            return mi.Color3f(
                float(self.red[k]) * c, float(self.green[k]) * c, float(self.blue[k]) * c
            )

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


__all__ = ["PLUGIN_NAME", "merl_lookup_index", "mitsuba_scene_snippet", "register"]
