"""sim: the simulated bench (serial devices, camera, scenes, sensor model)."""

from sim.bench import BenchState, SimBench, SimOperator, make_sim_bench
from sim.camera import SceneState, SimCamera
from sim.clock import RealClock, VirtualClock
from sim.dng import write_dng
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
from sim.scene import SimScene, load_scene
from sim.scripted_port import ScriptedPort
from sim.sensor import SensorModel
from sim.serial_sim import PtyServer, SimConnector, SimPort, TcpServer, serve_pty
from sim.turntable import SimTurntable

__all__ = [
    "PRESETS",
    "BenchState",
    "EnvironmentFeatures",
    "FaultInjector",
    "FaultPlan",
    "PtyServer",
    "RealClock",
    "SceneState",
    "ScriptedPort",
    "SensorModel",
    "SimBench",
    "SimCamera",
    "SimConnector",
    "SimLightStage",
    "SimOperator",
    "SimPort",
    "SimScene",
    "SimTurntable",
    "TcpServer",
    "VirtualClock",
    "features",
    "load_scene",
    "make_environment",
    "make_sim_bench",
    "mitsuba_bsdf_for",
    "mitsuba_eval",
    "render_sphere_mitsuba",
    "serve_pty",
    "sun_power",
    "write_dng",
]
