"""sim: the simulated bench (serial devices, camera, scenes, sensor model)."""

from sim.clock import RealClock, VirtualClock
from sim.environments import (
    PRESETS,
    EnvironmentFeatures,
    features,
    make_environment,
    sun_power,
)
from sim.faults import FaultInjector, FaultPlan
from sim.lightstage import SimLightStage
from sim.mitsuba import mitsuba_bsdf_for, mitsuba_eval, render_sphere_mitsuba
from sim.scripted_port import ScriptedPort
from sim.serial_sim import PtyServer, SimConnector, SimPort, serve_pty
from sim.turntable import SimTurntable

__all__ = [
    "PRESETS",
    "EnvironmentFeatures",
    "FaultInjector",
    "FaultPlan",
    "PtyServer",
    "RealClock",
    "ScriptedPort",
    "SimConnector",
    "SimLightStage",
    "SimPort",
    "SimTurntable",
    "VirtualClock",
    "features",
    "make_environment",
    "mitsuba_bsdf_for",
    "mitsuba_eval",
    "render_sphere_mitsuba",
    "serve_pty",
    "sun_power",
]
