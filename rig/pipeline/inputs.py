"""The files a single-image fit and a render read: an image, a normal map, an environment map,
a calibrated camera and a BRDF file, checked and turned into `Measurements` (what the fit
needs). Every check names the file at fault."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibrate.io import read_camera
from capture.exr import read_exr
from capture.video import _pixel_views
from reconstruct.brdffile import load_brdf
from reconstruct.colourspace import canonical_space
from reconstruct.envmap import Environment
from reconstruct.fit import flatten_measurements
from reconstruct.merl import read_merl
from rig.errors import ConfigError, InputError


@dataclass(frozen=True, eq=False)
class Measurements:
    """What the fit needs: masked pixels b (P, 3), world normals (P, 3), views (P, 3) or None
    (orthographic), the lighting (Environment / PointLights) and a description for the summary
    and the file's settings."""

    b: np.ndarray
    normals: np.ndarray
    views: np.ndarray | None
    lighting: object
    description: dict = field(default_factory=dict)
    colour_space: str = "linear-sRGB"


def read_rgb(path: str, what: str, *, with_space: bool = False):
    """An (H, W, 3) EXR; with ``with_space`` also its declared linear RGB space (the ``rig:space``
    attribute `rig process` and `rig calibrate` write) or None."""
    arr, meta = read_exr(path, with_metadata=True)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{path}: {what} has shape {arr.shape}; expected (H, W, 3) RGB")
    if not with_space:
        return arr
    space = meta.get("rig:space")
    if space is not None:
        try:
            space = canonical_space(json.loads(space), who=f"{path}: rig:space")
        except ValueError:
            space = canonical_space(space, who=f"{path}: rig:space")
    return arr, space


def input_space(args: argparse.Namespace, declared: dict[str, str | None]) -> str:
    """The linear RGB space of the inputs: ``--space`` if given, else what the files declare
    (they must agree), else linear sRGB."""
    given = {k: v for k, v in declared.items() if v is not None}
    if getattr(args, "space", None):
        space = canonical_space(args.space, who="--space")
        for path, v in given.items():
            if v != space:
                raise ConfigError(
                    f"--space {space}: {path} declares {v}; convert it or pass --space {v}"
                )
        return space
    if len(set(given.values())) > 1:
        raise ConfigError(
            "reconstruct: the inputs declare different colour spaces ("
            + ", ".join(f"{p}: {v}" for p, v in given.items())
            + "); they must be in one space"
        )
    return next(iter(given.values()), "linear-sRGB")


def camera_views(path: str | None, mask: np.ndarray) -> np.ndarray | None:
    """World view directions (P, 3) of the masked pixels toward a calibrated camera
    (``--camera calibration/camera.json``), or None (orthographic) without one."""
    if path is None:
        return None
    camera, _ = read_camera(path)
    if tuple(camera.image_size) != (mask.shape[1], mask.shape[0]):
        raise InputError(
            f"{path}: the camera's image is {camera.image_size[0]}x{camera.image_size[1]} but the "
            f"normal map is {mask.shape[1]}x{mask.shape[0]}; they must match"
        )
    return _pixel_views(camera, mask)


def read_environment(path: str, height: int | None):
    """An `Environment` from a lat-long EXR, downsampled (energy preserving) to ``height``."""
    arr = read_rgb(path, "environment map")
    try:
        env = Environment(arr)
        if height is not None and height < env.height:
            env = env.downsample(height)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
    return env


#: a radiance below -NEGATIVE_FRACTION x the image's 99th percentile is not noise: an HDR merge's
#: noise in the darkest pixels is ~1e-5 of its bright ones (read noise over a bracket of 16x)
NEGATIVE_FRACTION = 0.01

#: the share of object pixel values that may be that negative (dead pixels: up to ~1e-4)
MAX_NEGATIVE_SHARE = 1e-4


def check_radiance(values: np.ndarray, what: str) -> None:
    """Refuse object pixel radiances no camera measures (InputError with the pixel counts): more
    than MAX_NEGATIVE_SHARE of them below -NEGATIVE_FRACTION x the 99th percentile of their
    magnitude (negative beyond noise), or none above 0 (an all-black image)."""
    v = np.asarray(values, float).reshape(-1)
    floor = NEGATIVE_FRACTION * np.percentile(np.abs(v), 99)
    below = int(np.count_nonzero(v < -floor))
    if below > MAX_NEGATIVE_SHARE * v.size:
        raise InputError(
            f"{what}: negative radiance beyond noise: {below} of {v.size} object pixel values "
            f"are below -{floor:.3g} ({NEGATIVE_FRACTION:g} of the 99th percentile of their "
            f"magnitude; at most {MAX_NEGATIVE_SHARE * v.size:.0f} allowed); radiance is never "
            "negative: check how the image was made"
        )
    if not np.any(v > 0):
        raise InputError(
            f"{what}: all-black: none of its {v.size} object pixel values is above 0; "
            "nothing was measured"
        )


def measurements_from_images(args: argparse.Namespace) -> Measurements:
    """--image, --normals, --env -> Measurements (every check names the file at fault)."""
    image, image_space = read_rgb(args.image, "image", with_space=True)
    normals = read_rgb(args.normals, "normal map")
    if image.shape != normals.shape:
        raise InputError(
            f"{args.image}: image is {image.shape[1]}x{image.shape[0]} but normal map "
            f"{args.normals} is {normals.shape[1]}x{normals.shape[0]}; they must match"
        )
    if not np.all(np.isfinite(normals)):
        raise InputError(f"{args.normals}: normal map contains NaN or infinite values")
    env = read_environment(args.env, args.env_height)
    _, env_space = read_rgb(args.env, "environment map", with_space=True)
    space = input_space(args, {args.image: image_space, args.env: env_space})
    try:
        b, n, _, _ = flatten_measurements(image, normals)
    except InputError as exc:
        culprit = args.image if str(exc).startswith("image") else args.normals
        raise InputError(f"{culprit}: {exc}") from exc
    check_radiance(b, f"{args.image}: image")
    views = camera_views(args.camera, np.linalg.norm(normals, axis=2) >= 0.5)
    desc = {
        "source": "images",
        "image": str(args.image),
        "normals": str(args.normals),
        "env": str(args.env),
        "env_size": [env.height, env.width],
        "image_size": [image.shape[0], image.shape[1]],
        "camera": None if args.camera is None else str(args.camera),
        "colour_space": space,
    }
    return Measurements(b, n, views, env, desc, space)


#: input sources of `rig reconstruct`: name -> (is it requested?, reader)
SOURCES: dict[str, tuple[Callable[[argparse.Namespace], bool], Callable]] = {
    "images": (lambda a: a.image is not None, measurements_from_images),
}


def load_any_brdf(path: str):
    """A BRDF from a rig `.npz` file or a MERL `.binary`."""
    p = Path(path)
    if p.suffix == ".npz":
        return load_brdf(p)
    if p.suffix == ".binary":
        return read_merl(p)
    raise InputError(f"{path}: unknown BRDF file type {p.suffix!r}; expected .npz or .binary")


__all__ = [
    "SOURCES",
    "Measurements",
    "camera_views",
    "check_radiance",
    "input_space",
    "load_any_brdf",
    "measurements_from_images",
    "read_environment",
    "read_rgb",
]
