"""Mitsuba 3 as the independent reference renderer (a TEST dependency, imported lazily).

`render_sphere_mitsuba` renders a unit sphere at the origin under an `Environment` with the
orthographic camera of DESIGN.md (at +Z looking toward -Z, +Y up, image covering [-1, 1]^2), so
its pixels line up with `reconstruct.render_sphere_normals(size)`. Variant ``scalar_rgb``;
``path`` integrator with max_depth 2 (direct lighting only: a sphere has no interreflection);
box pixel filter; emitters hidden (outside the sphere the image is 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from reconstruct.brdf import BRDF, CookTorrance, Lambert
from reconstruct.envmap import Environment
from reconstruct.render import render_sphere_normals
from rig.errors import ConfigError, RigError

VARIANT = "scalar_rgb"


def _mi(variant: str = VARIANT):
    """Import mitsuba and select ``variant`` (default scalar_rgb), or raise a clear RigError."""
    try:
        import mitsuba as mi
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise RigError(
            "the Mitsuba reference renderer needs the 'mitsuba' package (a test dependency): "
            "pip install 'rig[test]'"
        ) from e
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def _rgb(value) -> dict[str, Any]:
    return {"type": "rgb", "value": [float(v) for v in np.broadcast_to(value, 3)]}


def mitsuba_bsdf_for(model: BRDF) -> dict[str, Any]:
    """The Mitsuba BSDF dict that is the same material as one of our models.

    `Lambert` -> ``diffuse``; `CookTorrance(fresnel="none")` -> ``roughconductor`` (GGX,
    alpha = roughness, material "none", specular_reflectance = specular); with a non-zero
    diffuse term the two are summed as a ``blendbsdf`` (weight w, reflectances divided by
    1 - w and w), which needs max(diffuse) + max(specular) <= 1. Anything else has no exact
    Mitsuba equivalent: ConfigError.
    """
    if isinstance(model, Lambert):
        return {"type": "diffuse", "reflectance": _rgb(model.albedo)}
    if isinstance(model, CookTorrance) and model.fresnel == "none":
        conductor = {
            "type": "roughconductor",
            "distribution": "ggx",
            "alpha": float(model.roughness),
            "material": "none",
            "specular_reflectance": _rgb(model.specular),
        }
        if not any(model.diffuse):
            return conductor
        # rho = (1 - w) [d / (1 - w)] / pi + w [s / w] lobe; Mitsuba wants both reflectances in
        # [0, 1], i.e. max(s) <= w <= 1 - max(d): take the middle of that interval
        d, sp = np.asarray(model.diffuse), np.asarray(model.specular)
        lo, hi = sp.max(), 1.0 - d.max()
        if lo > hi:
            raise ConfigError(
                f"mitsuba: {model!r} has max(diffuse) + max(specular) = {d.max() + lo:g} > 1; "
                "Mitsuba's blendbsdf can only sum reflectances up to 1"
            )
        w = 0.5 * (lo + hi)
        conductor["specular_reflectance"] = _rgb(sp / w)
        return {
            "type": "blendbsdf",
            "weight": float(w),
            "a": {"type": "diffuse", "reflectance": _rgb(d / (1.0 - w))},
            "b": conductor,
        }
    raise ConfigError(
        f"mitsuba: no exact Mitsuba equivalent of {model!r}; supported: Lambert, "
        "CookTorrance(fresnel='none')"
    )


def mitsuba_eval(bsdf: dict[str, Any], wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Mitsuba's own BRDF value rho(wi, wo) (N, 3) in 1/sr for local directions (N, 3).

    wi points to the light, wo to the camera, as everywhere in rig; Mitsuba's ``eval`` returns
    f cos(theta_light), which is divided out here. Loops in scalar mode: for tests (N ~ 1e3).
    """
    mi = _mi()
    b = mi.load_dict(bsdf)
    ctx = mi.BSDFContext()
    wi = np.atleast_2d(np.asarray(wi, dtype=float))
    wo = np.atleast_2d(np.asarray(wo, dtype=float))
    out = np.zeros((wi.shape[0], 3))
    for k, (li, vo) in enumerate(zip(wi, wo, strict=True)):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*vo)
        val = b.eval(ctx, si, mi.Vector3f(*li))
        out[k] = np.array(val) / li[2] if li[2] > 0 else 0.0
    return out


def render_sphere_mitsuba(
    bsdf: dict[str, Any],
    env: Environment,
    size: int = 128,
    spp: int = 256,
    seed: int = 0,
    *,
    upsample: int = 1,
    variant: str = VARIANT,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a unit sphere with Mitsuba: returns (image (size, size, 3) float64, normals).

    ``normals`` is `render_sphere_normals(size)`: the same pixel grid. The envmap emitter takes
    ``env.radiance`` directly (float32 bitmap, identity to_world; orientations agree by DESIGN.md
    section 2). Pixels at the silhouette are partly covered in Mitsuba (box filter) but wholly
    inside or outside in the normal map: compare interior pixels.

    Mitsuba interpolates the map bilinearly; `reconstruct.render` integrates each texel as a
    constant. On a smooth map the two agree to O(texel^2); with a sun a few texels wide they
    differ visibly on sharp lobes. ``upsample=k`` hands Mitsuba the map with each texel
    replicated k x k (the same piecewise-constant radiance; interpolation then blends only a
    1/k-texel band at texel edges), so Mitsuba renders the lighting our quadrature integrates.
    ``variant``: another RGB variant (e.g. ``llvm_ad_rgb``, which needs a system libLLVM).
    """
    mi = _mi(variant)
    if int(size) != size or size < 1 or int(spp) != spp or spp < 1:
        raise ConfigError(f"mitsuba: size={size!r}, spp={spp!r}; expected integers >= 1")
    if int(upsample) != upsample or upsample < 1:
        raise ConfigError(f"mitsuba: upsample={upsample!r}; expected an integer >= 1")
    rad = np.asarray(env.radiance, dtype=np.float32)
    if rad.shape[2] == 1:
        rad = np.repeat(rad, 3, axis=2)
    k = int(upsample)
    rad = np.ascontiguousarray(np.repeat(np.repeat(rad, k, axis=0), k, axis=1))
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True},
            "emitter": {"type": "envmap", "bitmap": mi.Bitmap(rad)},
            "sphere": {"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0, "bsdf": bsdf},
            "sensor": {
                "type": "orthographic",
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=[0.0, 0.0, 4.0], target=[0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0]
                ),
                "film": {
                    "type": "hdrfilm",
                    "width": int(size),
                    "height": int(size),
                    "rfilter": {"type": "box"},
                    "pixel_format": "rgb",
                },
                "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
            },
        }
    )
    img = np.array(mi.render(scene, seed=int(seed)), dtype=np.float64)
    return img, render_sphere_normals(int(size))


__all__ = ["VARIANT", "mitsuba_bsdf_for", "mitsuba_eval", "render_sphere_mitsuba"]
