"""Reconstruction: conventions, environment sampling, BRDF models, bases, system matrix, SpaRSA.

The names below are imported on first use (PEP 562), so that importing one submodule of
``reconstruct`` does not import them all."""

from __future__ import annotations

import sys
import types

from rig.lazy import lazy_exports

#: public name -> the module that defines it
_EXPORTS = {
    "BASES": "reconstruct.bases",
    "DEFAULT_BASIS": "reconstruct.bases",
    "make_basis": "reconstruct.bases",
    "PrincipledResidualBasis": "reconstruct.hybrid",
    "BRDF": "reconstruct.brdf",
    "MODELS": "reconstruct.brdf",
    "BlinnPhong": "reconstruct.brdf",
    "CookTorrance": "reconstruct.brdf",
    "Lambert": "reconstruct.brdf",
    "Ward": "reconstruct.brdf",
    "directional_albedo": "reconstruct.brdf",
    "make_brdf": "reconstruct.brdf",
    "export_merl": "reconstruct.brdffile",
    "load_brdf": "reconstruct.brdffile",
    "save_brdf": "reconstruct.brdffile",
    "Environment": "reconstruct.envmap",
    "PointLights": "reconstruct.envmap",
    "direction_to_latlong": "reconstruct.envmap",
    "latlong_directions": "reconstruct.envmap",
    "latlong_solid_angles": "reconstruct.envmap",
    "FittedBRDF": "reconstruct.fit",
    "fit_brdf": "reconstruct.fit",
    "fit_gram": "reconstruct.fit",
    "fit_system": "reconstruct.fit",
    "from_spherical": "reconstruct.frames",
    "half_diff": "reconstruct.frames",
    "half_diff_to_io": "reconstruct.frames",
    "io_angles": "reconstruct.frames",
    "normalize": "reconstruct.frames",
    "spherical": "reconstruct.frames",
    "tangent_frame": "reconstruct.frames",
    "to_local": "reconstruct.frames",
    "MerlBRDF": "reconstruct.merl",
    "read_merl": "reconstruct.merl",
    "tabulate_merl": "reconstruct.merl",
    "write_merl": "reconstruct.merl",
    "PlausibilityReport": "reconstruct.plausibility",
    "plausibility": "reconstruct.plausibility",
    "render": "reconstruct.render",
    "render_sphere_normals": "reconstruct.render",
    "Gram": "reconstruct.sparsa",
    "SparsaResult": "reconstruct.sparsa",
    "sparsa": "reconstruct.sparsa",
    "assemble": "reconstruct.system",
    "assemble_direct": "reconstruct.system",
    "select_pixels": "reconstruct.system",
}


class _Face(types.ModuleType):
    """The package: a public function named as its own submodule (`render`, `sparsa`,
    `plausibility`) stays the function when the submodule is imported, as the eager
    ``from reconstruct.render import render`` left it."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name) == f"{__name__}.{name}":
            return  # the import system binding the submodule: the function keeps the name
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Face


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())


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
    "PrincipledResidualBasis",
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
