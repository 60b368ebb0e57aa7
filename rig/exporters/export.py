"""``rig brdf export``: a BRDF file as a MERL table or an RGL ``.bsdf`` tensor file (the BRDF
itself), or projected onto the principled model and written in a renderer's format
(`rig.exporters.write_material`), with an albedo texture when the file has spatial maps, the
projection error under the novel-lighting set and the held parameters stated, and in the
Mitsuba and pbrt scenes the RGL file beside them as the measured route."""

from __future__ import annotations

import argparse
import sys

from reconstruct.brdffile import export_merl, load_brdf
from reconstruct.coverage import recorded_theta_d_max
from reconstruct.principled import environment_errors, project_principled
from rig.errors import ConfigError
from rig.exporters import FORMATS, MEASURED_FORMATS, TEXTURE_FORMATS, check_output, write_material
from rig.exporters.rgl import rgl_for, write_rgl
from rig.exporters.texture import spatial_albedo_texture
from rig.pipeline.inputs import load_any_brdf
from rig.pipeline.novel import novel_environments
from rig.pipeline.render import brdf_scale

#: `rig brdf export`: sphere (pixels) and environment height of the novel-lighting error
EXPORT_SPHERE_SIZE = 48

EXPORT_ENV_HEIGHT = 32


def export_brdf(args: argparse.Namespace) -> int:
    """``rig brdf export``: a BRDF file as a MERL table or a principled material in another
    renderer's format (with the projection error printed); the exit code."""
    if args.format not in FORMATS:
        raise ConfigError(
            f"brdf export: format {args.format!r} is unknown; valid formats: {', '.join(FORMATS)}"
        )
    if args.format == "merl":
        brdf = load_brdf(args.brdf)
        export_merl(brdf, args.out)
        print(f"Exported {args.brdf} as MERL .binary ({brdf_scale(brdf)} scale) to {args.out}.")
        return 0
    if args.format != "rgl":  # a wrong suffix fails before the projection
        check_output(args.format, args.out)
    brdf = load_any_brdf(args.brdf)
    print(f"Projecting {args.brdf} onto the principled model ...", file=sys.stderr)
    observed = getattr(args, "observed_theta_d", None)
    if observed is None:  # the region the BRDF file records as observed, if it does
        observed = recorded_theta_d_max(getattr(brdf, "settings", None) or {})
    fit = project_principled(brdf, theta_d_max_deg=observed)
    if args.format == "rgl":
        out = write_rgl(args.out, rgl_for(brdf, fit.material))
        print(f"Exported {args.brdf} as an RGL .bsdf tensor file (linear-sRGB; NDF GGX alpha "
              f"{fit.material.specular_roughness**2:.4g} from the principled projection) "
              f"to {out}.")  # fmt: skip
        return 0
    measured = rgl_for(brdf, fit.material) if args.format in MEASURED_FORMATS else None
    envs = novel_environments(EXPORT_ENV_HEIGHT)
    errors = environment_errors(brdf, fit.material, envs, size=EXPORT_SPHERE_SIZE)
    texture = None
    if args.format in TEXTURE_FORMATS:
        texture = spatial_albedo_texture(args.brdf, args.calibration)
    out = write_material(fit.material, args.format, args.out, name=args.name, texture=texture,
                         note=fit.summary(), measured=measured)  # fmt: skip
    for key, value in fit.material.params().items():
        text = ", ".join(f"{v:.4g}" for v in value) if isinstance(value, list) else f"{value:.4g}"
        print(f"  {key} = {text}")
    if texture is not None:
        print(f"  base_color written as a texture {texture.albedo.shape[1]}x"
              f"{texture.albedo.shape[0]} (the value above is the pixel average): "
              f"{texture.source}")  # fmt: skip
    novel = ", ".join(f"{k} {v:.2%}" for k, v in errors.items())
    print(f"Projection: {fit.summary()}; sphere renders under {novel}.")
    scale = brdf_scale(brdf)
    print(f"Exported {args.brdf} as {args.format} ({fit.colour_space}, {scale} scale) to {out}.")
    return 0


__all__ = ["export_brdf"]
