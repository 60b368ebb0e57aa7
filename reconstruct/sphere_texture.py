"""Camera-grid maps of a sphere resampled onto a texture over its surface (issue 12: the maps the
exports carry).

Texture parametrisation (glTF's UV sphere of `rig.exporters.gltf.uv_sphere`, and Mitsuba 3's
``sphere`` shape under `MITSUBA_SPHERE_TO_OBJECT`): texel (row i, col j) of an H x W texture is
the object-frame direction

```
theta = pi * (i + 0.5) / H          phi = 2 * pi * (j + 0.5) / W
d = (sin(theta) sin(phi),  cos(theta),  sin(theta) cos(phi))
```

so u = phi / 2 pi, v = theta / pi, row 0 at the top (+Y, glTF's v = 0 and Mitsuba's bitmap row 0
alike). Mitsuba's sphere has u = atan2(y, x) / 2 pi, v = acos(z) / pi in its own frame (checked
by ray-intersecting mitsuba 3.9's ``sphere``), hence the cyclic permutation of axes.

The object frame is the turntable's at commanded angle 0: a pixel with world normal n seen at
turntable angle a has object normal Rot(axis, -scale * a) n (the turntable turns the object
right-handed about its calibrated axis). Each view is interpolated at the texels it sees (linear
interpolation over the Delaunay triangles of its pixels' normals, projected on the image plane:
one-to-one on the visible half of a convex object), the views merged weighted by n . v
(how squarely the texel is seen, v = (0, 0, 1), the camera of DESIGN.md; n . v below
`MIN_NDOTV` counts as not seen), and a texel no view sees is marked (``seen`` False) and filled
with the value of the nearest seen texel on the sphere (great-circle distance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig.errors import InputError

#: Mitsuba sphere frame -> our object frame (columns: where Mitsuba's x, y, z go)
MITSUBA_SPHERE_TO_OBJECT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
VIEW = np.array([0.0, 0.0, 1.0])
#: texels a view sees more obliquely than this n . v take nothing from it (grazing pixels at the
#: outline are the least reliable: on the simulated `tex` session a few fitted albedos there
#: reach 11, which the fill would spread over a pole)
MIN_NDOTV = 0.2


@dataclass(frozen=True, eq=False)
class SphereTexture:
    """``values`` (H, W, C) float, ``seen`` (H, W) bool (False: filled by the nearest seen
    texel), ``weight`` (H, W) the summed n . v of the views that saw each texel."""

    values: np.ndarray
    seen: np.ndarray
    weight: np.ndarray


def texel_directions(height: int, width: int) -> np.ndarray:
    """(H, W, 3) object-frame unit directions of the texel centres."""
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = 2 * np.pi * (np.arange(width) + 0.5) / width
    T, P = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([np.sin(T) * np.sin(P), np.cos(T), np.sin(T) * np.cos(P)], axis=-1)


def direction_uv(directions: np.ndarray) -> np.ndarray:
    """(..., 2) texture coordinates (u, v) in [0, 1) x [0, 1] of object-frame unit directions."""
    d = np.asarray(directions, float)
    u = np.mod(np.arctan2(d[..., 0], d[..., 2]) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return np.stack([u, v], axis=-1)


def turntable_rotation(axis, angle_deg: float) -> np.ndarray:
    """(3, 3) right-handed rotation by angle_deg about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    t = np.radians(angle_deg)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _view_at_texels(normals: np.ndarray, values: np.ndarray, rot: np.ndarray, dirs: np.ndarray):
    """(values (T, C), n . v (T,)) of one view at the texels ``dirs`` (T, 3), n . v 0 where the
    view does not see the texel (outside its pixels' normals, or n . v < `MIN_NDOTV`)."""
    from scipy.interpolate import LinearNDInterpolator

    world = dirs @ rot.T
    ndotv = world @ VIEW
    out = np.zeros((len(dirs), values.shape[1]))
    front = ndotv >= MIN_NDOTV
    if len(normals) < 3 or not front.any():
        return out, np.zeros(len(dirs))
    interp = LinearNDInterpolator(normals[:, :2], values)
    got = interp(world[front, :2])
    ok = np.all(np.isfinite(got), axis=1)
    idx = np.flatnonzero(front)[ok]
    out[idx] = got[ok]
    w = np.zeros(len(dirs))
    w[idx] = ndotv[idx]
    return out, w


def resample_views(
    views: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    axis,
    height: int,
    *,
    scale: float = 1.0,
) -> SphereTexture:
    """The H x 2H texture of camera-grid maps: ``views`` are (world normals (H', W', 3), values
    (H', W', C), turntable angle deg); pixels with normals of length < 0.5 are outside."""
    if height < 2:
        raise InputError(f"texture: height {height} is not allowed; use >= 2 texels")
    if not views:
        raise InputError("texture: no views to resample")
    dirs = texel_directions(height, 2 * height).reshape(-1, 3)
    n_ch = np.asarray(views[0][1]).shape[-1]
    acc = np.zeros((len(dirs), n_ch))
    wsum = np.zeros(len(dirs))
    for normals, values, angle in views:
        normals, values = np.asarray(normals, float), np.asarray(values, float)
        if values.shape[:2] != normals.shape[:2] or values.shape[-1] != n_ch:
            raise InputError(f"texture: view at {angle:g} deg has maps {values.shape} for "
                             f"normals {normals.shape}; they must share the pixel grid")  # fmt: skip
        length = np.linalg.norm(normals, axis=-1)
        inside = length >= 0.5
        n = normals[inside] / length[inside][:, None]
        rot = turntable_rotation(axis, scale * float(angle))
        val, w = _view_at_texels(n, values[inside], rot, dirs)
        acc += w[:, None] * val
        wsum += w
    seen = wsum > 0
    if not seen.any():
        raise InputError("texture: no view sees any texel (no pixel inside the normal maps)")
    out = np.zeros_like(acc)
    out[seen] = acc[seen] / wsum[seen][:, None]
    if not seen.all():
        from scipy.spatial import cKDTree

        _, near = cKDTree(dirs[seen]).query(dirs[~seen])
        out[~seen] = out[seen][near]
    shape = (height, 2 * height)
    return SphereTexture(out.reshape(*shape, n_ch), seen.reshape(shape), wsum.reshape(shape))


__all__ = [
    "MIN_NDOTV",
    "MITSUBA_SPHERE_TO_OBJECT",
    "SphereTexture",
    "direction_uv",
    "resample_views",
    "texel_directions",
    "turntable_rotation",
]
