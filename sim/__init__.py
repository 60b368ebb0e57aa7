"""sim: the simulated bench (serial devices, camera, scenes, sensor model).

The names below are imported on first use (PEP 562), so that importing one submodule of
``sim`` does not import them all."""

from __future__ import annotations

from rig.lazy import lazy_exports

#: public name -> the module that defines it
_EXPORTS = {
    "BenchState": "sim.bench",
    "SimBench": "sim.bench",
    "SimOperator": "sim.bench",
    "make_sim_bench": "sim.bench",
    "SceneState": "sim.camera",
    "SimCamera": "sim.camera",
    "RealClock": "sim.clock",
    "VirtualClock": "sim.clock",
    "write_dng": "sim.dng",
    "PRESETS": "sim.environments",
    "EnvironmentFeatures": "sim.environments",
    "features": "sim.environments",
    "make_environment": "sim.environments",
    "sun_power": "sim.environments",
    "FaultInjector": "sim.faults",
    "FaultPlan": "sim.faults",
    "SimLightStage": "sim.lightstage",
    "mitsuba_bsdf_for": "sim.mitsuba",
    "mitsuba_eval": "sim.mitsuba",
    "render_sphere_mitsuba": "sim.mitsuba",
    "SimScene": "sim.scene",
    "load_scene": "sim.scene",
    "ScriptedPort": "sim.scripted_port",
    "SensorModel": "sim.sensor",
    "PtyServer": "sim.serial_sim",
    "SimConnector": "sim.serial_sim",
    "SimPort": "sim.serial_sim",
    "TcpServer": "sim.serial_sim",
    "serve_pty": "sim.serial_sim",
    "SimTurntable": "sim.turntable",
}


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())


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
