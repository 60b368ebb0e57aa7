"""Reconstruction: conventions, environment sampling, BRDF models, bases, system matrix, SpaRSA."""

from reconstruct.brdf import (
    BRDF,
    MODELS,
    BlinnPhong,
    CookTorrance,
    Lambert,
    Ward,
    directional_albedo,
    make_brdf,
)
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
from reconstruct.merl import MerlBRDF, read_merl, tabulate_merl, write_merl
from reconstruct.render import render, render_sphere_normals

__all__ = [
    "BRDF",
    "MODELS",
    "BlinnPhong",
    "CookTorrance",
    "Environment",
    "Lambert",
    "MerlBRDF",
    "PointLights",
    "Ward",
    "direction_to_latlong",
    "directional_albedo",
    "from_spherical",
    "half_diff",
    "half_diff_to_io",
    "io_angles",
    "latlong_directions",
    "latlong_solid_angles",
    "make_brdf",
    "normalize",
    "read_merl",
    "render",
    "render_sphere_normals",
    "spherical",
    "tabulate_merl",
    "tangent_frame",
    "to_local",
    "write_merl",
]
