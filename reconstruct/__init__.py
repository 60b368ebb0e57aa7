"""Reconstruction: conventions, environment sampling, BRDF models, bases, system matrix, SpaRSA."""

from reconstruct.bases import BASES, DEFAULT_BASIS, make_basis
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
from reconstruct.brdffile import export_merl, load_brdf, save_brdf
from reconstruct.envmap import (
    Environment,
    PointLights,
    direction_to_latlong,
    latlong_directions,
    latlong_solid_angles,
)
from reconstruct.fit import FittedBRDF, fit_brdf, fit_gram, fit_system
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
from reconstruct.plausibility import PlausibilityReport, plausibility
from reconstruct.render import render, render_sphere_normals
from reconstruct.sparsa import Gram, SparsaResult, sparsa
from reconstruct.system import assemble, assemble_direct, select_pixels

__all__ = [
    "BASES",
    "BRDF",
    "DEFAULT_BASIS",
    "MODELS",
    "BlinnPhong",
    "CookTorrance",
    "Environment",
    "FittedBRDF",
    "Gram",
    "Lambert",
    "MerlBRDF",
    "PlausibilityReport",
    "PointLights",
    "SparsaResult",
    "Ward",
    "assemble",
    "assemble_direct",
    "direction_to_latlong",
    "directional_albedo",
    "export_merl",
    "fit_brdf",
    "fit_gram",
    "fit_system",
    "from_spherical",
    "half_diff",
    "half_diff_to_io",
    "io_angles",
    "latlong_directions",
    "latlong_solid_angles",
    "load_brdf",
    "make_basis",
    "make_brdf",
    "normalize",
    "plausibility",
    "read_merl",
    "render",
    "render_sphere_normals",
    "save_brdf",
    "select_pixels",
    "sparsa",
    "spherical",
    "tabulate_merl",
    "tangent_frame",
    "to_local",
    "write_merl",
]
