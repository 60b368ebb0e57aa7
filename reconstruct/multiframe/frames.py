"""Multi-frame measurements: `Frame`, lazy frame sources, turntable frames, frame selection.

Every frame of a capture (a light-stage LED, a turntable turn, a video frame under probed
lighting) is a `Frame`: measured pixels (P, C), world normals (P, 3), view directions (P, 3), the
pixels' world surface points (P, 3) when the lighting is near-field, the lighting it was taken
under (an `Environment`, distant `PointLights` or `NearLights` at calibrated positions) and its
rows' weights (inverse noise variance). Each frame contributes P rows of the system A x = b of
every colour channel (`reconstruct.multiframe.normal_equations`).

Pure numpy: no files, no printing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np

from reconstruct.envmap import Environment, NearLights, PointLights, direction_to_latlong
from rig.errors import ConfigError, InputError

Lighting = Environment | PointLights | NearLights
Progress = Callable[[int, int], None]
"""progress(frames_done, frames_total)"""


@dataclass(frozen=True, eq=False)
class Frame:
    """One measurement: P pixels of one image under one lighting.

    pixels (P, C) linear radiance; normals (P, 3) world unit normals; views (P, 3) world unit
    directions toward the camera, or None for the default orthographic camera (0, 0, 1);
    lighting an `Environment`, `PointLights` or `NearLights` with C channels; points (P, 3) the
    pixels' world surface points in metres (needed by `NearLights`, else unused); weight > 0 the
    inverse noise variance of the rows, a number or one per pixel (P,) (rows are scaled by
    sqrt(weight); a pixel of weight 0 is not valid in this frame, clipped, near black or in
    shadow: frames of one view hold the same pixels, not the same valid ones); kind a label of the frame's class for reports ("leds", "environment", ...).
    """

    pixels: np.ndarray
    normals: np.ndarray
    lighting: Lighting
    views: np.ndarray | None = None
    weight: float | np.ndarray = 1.0
    name: str = ""
    points: np.ndarray | None = None
    kind: str = ""

    def __post_init__(self):
        who = f"frame {self.name!r}" if self.name else "frame"
        b = np.asarray(self.pixels, dtype=float)
        if b.ndim == 1:
            b = b[:, None]
        n = np.asarray(self.normals, dtype=float)
        if b.ndim != 2 or n.ndim != 2 or n.shape != (b.shape[0], 3):
            raise InputError(
                f"{who}: pixels {np.shape(self.pixels)} and normals {np.shape(self.normals)} "
                "do not match; expected (P, C) and (P, 3)"
            )
        if b.shape[0] == 0:
            raise InputError(f"{who}: has no pixels (empty mask?)")
        if not np.all(np.isfinite(b)):
            raise InputError(f"{who}: pixels contain NaN or infinite values")
        if not np.all(np.isfinite(n)):
            raise InputError(f"{who}: normals contain NaN or infinite values")
        if not isinstance(self.lighting, Environment | PointLights | NearLights):
            raise InputError(
                f"{who}: lighting is a {type(self.lighting).__name__}; "
                "expected an Environment, PointLights or NearLights"
            )
        c = self.lighting.weighted.shape[1]
        if b.shape[1] != c:
            raise InputError(
                f"{who}: pixels have {b.shape[1]} channel(s) but the lighting has {c}; "
                "they must match"
            )
        object.__setattr__(self, "pixels", b)
        object.__setattr__(self, "normals", n)
        if self.views is not None:
            v = np.asarray(self.views, dtype=float)
            if v.shape == (3,):
                v = np.broadcast_to(v, n.shape)
            if v.shape != n.shape or not np.all(np.isfinite(v)):
                raise InputError(
                    f"{who}: views {np.shape(self.views)} must be finite, (3,) or (P, 3) "
                    f"with P = {n.shape[0]}"
                )
            object.__setattr__(self, "views", v)
        if self.points is not None:
            x = np.asarray(self.points, dtype=float)
            if x.shape != n.shape or not np.all(np.isfinite(x)):
                raise InputError(
                    f"{who}: points {np.shape(self.points)} must be finite (P, 3) metres with "
                    f"P = {n.shape[0]}"
                )
            object.__setattr__(self, "points", x)
        elif isinstance(self.lighting, NearLights):
            raise InputError(
                f"{who}: near-field lighting (light positions) needs the pixels' surface points"
            )
        w = np.asarray(self.weight, dtype=float)
        bad = w.shape not in ((), (n.shape[0],)) or not np.all(np.isfinite(w)) or np.any(w < 0)
        if bad or (w.ndim == 0 and w <= 0):
            raise InputError(
                f"{who}: weight must be a finite number > 0 or {n.shape[0]} of them (one per "
                f"pixel, >= 0; 0 drops a pixel from this frame), got shape {w.shape}"
            )
        object.__setattr__(self, "weight", float(w) if w.ndim == 0 else w)

    @property
    def n_pixels(self) -> int:
        return self.pixels.shape[0]

    def subset(self, rows: np.ndarray) -> Frame:
        """The same frame restricted to pixel ``rows`` (an index array or boolean mask)."""

        def pick(a):
            return None if a is None else a[rows]

        w = self.weight[rows] if isinstance(self.weight, np.ndarray) else self.weight
        return replace(
            self,
            pixels=self.pixels[rows],
            normals=self.normals[rows],
            views=pick(self.views),
            points=pick(self.points),
            weight=w,
        )

    @property
    def n_channels(self) -> int:
        return self.pixels.shape[1]

    @classmethod
    def from_image(
        cls,
        image: np.ndarray,
        normal_map: np.ndarray,
        lighting: Lighting,
        *,
        views: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        weight: float | np.ndarray = 1.0,
        name: str = "",
        points: np.ndarray | None = None,
        kind: str = "",
    ) -> Frame:
        """A frame from an image (H, W, C) and a normal map (H, W, 3) of the same size.

        The object is where the normal has length >= 0.5 (DESIGN.md section 2), further limited
        by ``mask`` (H, W) bool if given. ``views`` is None, (3,) or (H, W, 3); ``points`` None
        or (H, W, 3) world surface points (m); ``weight`` a number or (H, W) per pixel.
        """
        img = np.asarray(image, dtype=float)
        nm = np.asarray(normal_map, dtype=float)
        if img.ndim == 2:
            img = img[..., None]
        who = f"frame {name!r}" if name else "frame"
        if img.ndim != 3 or nm.ndim != 3 or nm.shape[2] != 3 or img.shape[:2] != nm.shape[:2]:
            raise InputError(
                f"{who}: image {np.shape(image)} and normal map {np.shape(normal_map)} differ "
                "in size; expected (H, W, C) and (H, W, 3) with the same H, W"
            )
        length = np.linalg.norm(np.nan_to_num(nm), axis=2)
        sel = length >= 0.5
        if mask is not None:
            m = np.asarray(mask, dtype=bool)
            if m.shape != sel.shape:
                raise InputError(f"{who}: mask {m.shape} does not match the image {sel.shape}")
            sel &= m
        v = None
        if views is not None:
            v = np.asarray(views, dtype=float)
            v = v if v.shape == (3,) else v[sel]
        n = nm[sel] / length[sel][:, None]
        x = None if points is None else np.asarray(points, dtype=float)[sel]
        w = np.asarray(weight, dtype=float)
        w = float(w) if w.ndim == 0 else w[sel]
        return cls(img[sel], n, lighting, views=v, weight=w, name=name, points=x, kind=kind)


def shot_noise_weights(pixels: np.ndarray, floor: float = 0.01) -> np.ndarray:
    """Per-pixel weights (P,) for shot-noise-limited pixels (P, C): variance grows with the
    signal, so weight = 1 / max(mean over channels, floor x the frame's mean), normalised to a
    mean of 1. Keeps a frame's few highlight pixels from outweighing the rest of it."""
    s = np.asarray(pixels, dtype=float).mean(axis=1)
    ref = max(float(s.mean()), np.finfo(float).tiny)
    w = 1.0 / np.maximum(s, floor * ref)
    return w / w.mean()


def turntable_frame(
    pixels: np.ndarray,
    normals_object: np.ndarray,
    environment: Environment,
    angle_deg: float,
    *,
    views: np.ndarray | None = None,
    weight: float = 1.0,
    name: str = "",
) -> Frame:
    """A frame taken with the object turned by ``angle_deg`` on the turntable (about +Y),
    expressed in the object's own frame: normals stay the object's, the fixed world
    environment becomes ``environment.rotated_y(-angle)`` and the views turn by -angle too.

    normals_object (P, 3): the normals of the pixels' surface points at angle 0; views None
    (the default camera, (0, 0, 1) in the world) or (P, 3) world directions.
    """
    a = math.radians(float(angle_deg))
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # R_y(a), world <- object
    n = np.asarray(normals_object, dtype=float)
    v_world = np.broadcast_to(
        np.array([0.0, 0.0, 1.0]) if views is None else np.asarray(views, float), n.shape
    )
    v_obj = v_world @ rot  # R^T v
    return Frame(
        pixels,
        n,
        environment.rotated_y(-a),
        views=v_obj,
        weight=weight,
        name=name or f"turntable {angle_deg:g} deg",
    )


@runtime_checkable
class FrameSource(Protocol):
    """A lazy, picklable sequence of frames (a session, a video): ``len(source)`` frames and
    ``source.load(i) -> Frame``. Workers of a Dask cluster call ``load`` themselves, so the
    source must be cheap to pickle (paths and settings, not pixels)."""

    def __len__(self) -> int: ...

    def load(self, index: int) -> Frame: ...


Frames = Sequence[Frame] | FrameSource


def get_frame(frames: Frames, index: int) -> Frame:
    """Frame ``index`` of a list of frames or of a `FrameSource`."""
    if isinstance(frames, FrameSource) and not isinstance(frames, Sequence):
        return frames.load(index)
    return frames[index]


# -- choosing frames by the novelty of their lighting -------------------------------------------


def lighting_signature(lighting: Lighting, height: int = 8) -> np.ndarray:
    """A unit vector (2 height^2,) describing where the light comes from: the lighting's power
    (channel mean of L dw) binned on a coarse (height, 2 height) lat-long grid."""
    w = lighting.weighted.mean(axis=1)
    dirs = lighting.directions
    if isinstance(lighting, Environment) and lighting.height % height == 0:
        grid = lighting.weighted.mean(axis=1).reshape(lighting.height, lighting.width)
        f = lighting.height // height
        sig = grid.reshape(height, f, 2 * height, f).sum(axis=(1, 3)).reshape(-1)
    else:
        r, c = direction_to_latlong(dirs, height, 2 * height)
        ri = np.clip(np.rint(r).astype(int), 0, height - 1)
        ci = np.mod(np.rint(c).astype(int), 2 * height)
        sig = np.zeros(height * 2 * height)
        np.add.at(sig, ri * 2 * height + ci, w)
    norm = np.linalg.norm(sig)
    return sig / norm if norm > 0 else sig


def select_by_novelty(
    signatures: np.ndarray,
    *,
    max_frames: int | None = None,
    min_novelty: float = 0.0,
) -> np.ndarray:
    """Indices of frames chosen greedily by the novelty of their lighting.

    signatures (F, D) unit vectors (`lighting_signature`). Novelty of a frame = 1 - its largest
    cosine similarity with any frame already chosen. Starts from frame 0, then repeatedly takes
    the most novel frame while it is at least ``min_novelty`` novel and fewer than
    ``max_frames`` are chosen. Returned in increasing order.
    """
    s = np.asarray(signatures, dtype=float)
    if s.ndim != 2 or s.shape[0] == 0:
        raise InputError(f"novelty selection: signatures {s.shape} must be (F, D) with F >= 1")
    if not 0.0 <= min_novelty <= 1.0:
        raise ConfigError(f"novelty threshold {min_novelty} must be within [0, 1]")
    limit = s.shape[0] if max_frames is None else int(max_frames)
    if limit < 1:
        raise ConfigError(f"max frames {max_frames} must be >= 1")
    chosen = [0]
    sim = s @ s[0]
    while len(chosen) < limit:
        novelty = 1.0 - sim
        novelty[chosen] = -np.inf
        j = int(np.argmax(novelty))
        if not np.isfinite(novelty[j]) or novelty[j] < min_novelty:
            break
        chosen.append(j)
        sim = np.maximum(sim, s @ s[j])
    return np.array(sorted(chosen), dtype=int)


__all__ = [
    "Frame",
    "FrameSource",
    "Frames",
    "Lighting",
    "Progress",
    "get_frame",
    "lighting_signature",
    "select_by_novelty",
    "shot_noise_weights",
    "turntable_frame",
]
