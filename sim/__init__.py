"""sim: the simulated bench (serial devices, camera, scenes, sensor model)."""

from sim.environments import (
    PRESETS,
    EnvironmentFeatures,
    features,
    make_environment,
    sun_power,
)
from sim.mitsuba import mitsuba_bsdf_for, mitsuba_eval, render_sphere_mitsuba

__all__ = [
    "PRESETS",
    "EnvironmentFeatures",
    "features",
    "make_environment",
    "mitsuba_bsdf_for",
    "mitsuba_eval",
    "render_sphere_mitsuba",
    "sun_power",
]
