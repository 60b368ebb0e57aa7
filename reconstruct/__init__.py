"""Reconstruction: conventions, environment sampling, BRDF models, bases, system matrix, SpaRSA."""

from reconstruct.envmap import (
    Environment,
    PointLights,
    direction_to_latlong,
    latlong_directions,
    latlong_solid_angles,
)
from reconstruct.frames import (
    from_spherical,
    half_diff,
    half_diff_to_io,
    io_angles,
    normalize,
    spherical,
    tangent_frame,
    to_local,
)

__all__ = [
    "Environment",
    "PointLights",
    "direction_to_latlong",
    "from_spherical",
    "half_diff",
    "half_diff_to_io",
    "io_angles",
    "latlong_directions",
    "latlong_solid_angles",
    "normalize",
    "spherical",
    "tangent_frame",
    "to_local",
]
