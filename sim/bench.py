"""The simulated bench as roles: turntable, lights, camera and operator over one live state.

`make_sim_bench(config=None, scene=None, seed=0)` opens the simulated turntable and light stage
behind the real drivers (`rig.bench.open_devices(config, sim=True)`: the rig protocol over
in-process simulated ports on a virtual clock), a `SimOperator` for what no motor does, and a
`SimCamera` that renders what they are doing at every exposure:

```
sb = make_sim_bench()
sb.turntable.move_to(30.0)               # rig.devices.roles.Rotator (deg)
sb.lights.set_levels({4: 1.0})           # rig.devices.roles.Lights (levels in [0, 1])
sb.operator.request("show-board", view=2)  # rig.devices.roles.Operator
sb.camera.expose(0.01, Path("f.dng"))    # rig.devices.roles.Camera -> Exposure (a real DNG)
sb.close()
```

`BenchState` is the live state the camera reads: the physical table angle
(``devices.sim.turntable.angle_deg``), the LED levels (``devices.sim.lightstage.levels``) and
what the operator did (``environment_on``, ``board_view``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.bench import open_devices
from rig.config import BenchConfig, load_config
from rig.devices.roles import Lights, Rotator
from rig.errors import ConfigError
from sim.camera import SimCamera
from sim.scene import SimScene, load_scene
from sim.sensor import SensorModel

ACTIONS = ("show-board", "hide-board", "environment-on", "environment-off")


@dataclass
class BenchState:
    """What the simulated bench is doing now (read by `SimCamera` at every exposure)."""

    turntable: Any  # anything with angle_deg (deg), e.g. sim.turntable.SimTurntable
    lightstage: Any  # anything with levels ((K,) in [0, 1]), e.g. sim.lightstage.SimLightStage
    environment_on: bool = False
    board_view: int | None = None

    @property
    def angle_deg(self) -> float:
        """The turntable's physical angle (deg)."""
        return float(self.turntable.angle_deg)

    @property
    def levels(self) -> np.ndarray:
        """(K,) LED levels in [0, 1]."""
        return np.asarray(self.lightstage.levels, dtype=float)


@dataclass
class SimOperator:
    """The person at the simulated bench: places the board, turns the environment on and off.

    Satisfies `rig.devices.roles.Operator`; every request is checked and recorded in ``history``.
    """

    state: BenchState
    board_views: int
    history: list[tuple[str, dict]] = field(default_factory=list)

    def request(self, action: str, **details: object) -> None:
        if action == "show-board":
            view = details.get("view")
            if isinstance(view, bool) or not isinstance(view, (int, np.integer)):
                raise ConfigError(
                    f"sim operator: show-board needs view=<int>, got {view!r}; "
                    f"valid views are 0..{self.board_views - 1}"
                )
            if not 0 <= int(view) < self.board_views:
                raise ConfigError(
                    f"sim operator: board view {view} is not defined; "
                    f"valid views are 0..{self.board_views - 1}"
                )
            self.state.board_view = int(view)
        elif action == "hide-board":
            self.state.board_view = None
        elif action == "environment-on":
            self.state.environment_on = True
        elif action == "environment-off":
            self.state.environment_on = False
        else:
            raise ConfigError(
                f"sim operator: action {action!r} is not known; valid: {', '.join(ACTIONS)}"
            )
        self.history.append((action, dict(details)))


@dataclass
class SimBench:
    """The simulated bench: ``turntable`` (Rotator), ``lights`` (Lights), ``camera`` (Camera, a
    `SimCamera`), ``operator`` (Operator, a `SimOperator`); ``state`` is what the camera reads and
    ``devices`` the underlying `rig.bench.Devices` (``devices.sim`` the simulated devices)."""

    devices: Any
    camera: SimCamera
    operator: SimOperator
    state: BenchState

    @property
    def turntable(self) -> Rotator:
        return self.devices.turntable

    @property
    def lights(self) -> Lights:
        return self.devices.lights

    @property
    def scene(self) -> SimScene:
        return self.camera.scene

    def close(self) -> None:
        """Close the camera and the devices (lights off, ports freed)."""
        self.camera.close()
        self.devices.close()

    def __enter__(self) -> SimBench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_sim_bench(
    config: BenchConfig | None = None,
    scene: SimScene | None = None,
    seed: int = 0,
    *,
    sensor: SensorModel | None = None,
    environment: Any = None,
    clock: Any = None,
    faults: Any = None,
) -> SimBench:
    """Open the simulated bench of ``config`` (None: the default bench) showing ``scene`` (None:
    the default scene with the config's LED positions). ``seed`` seeds the camera's noise;
    ``sensor`` / ``environment`` override the default sensor model and the scene's environment;
    ``clock`` / ``faults`` go to `rig.bench.open_devices`."""
    config = config if config is not None else load_config(None)
    positions = config.lightstage.led_positions
    if scene is None:
        scene = load_scene(None, led_positions=positions)
    scene_leds = np.asarray(scene.led_positions, dtype=float).reshape(-1, 3)
    if scene_leds.shape != positions.shape or not np.allclose(scene_leds, positions):
        raise ConfigError(
            f"sim bench: the scene has {scene_leds.shape[0]} LEDs that are not the "
            f"{positions.shape[0]} of {config.source}; load the scene with "
            "load_scene(path, led_positions=config.lightstage.led_positions)"
        )
    devices = open_devices(config, sim=True, clock=clock, faults=faults)
    try:
        state = BenchState(devices.sim.turntable, devices.sim.lightstage)
        camera = SimCamera(scene, state, sensor=sensor, seed=seed, environment=environment)
        operator = SimOperator(state, len(scene.board.views))
    except BaseException:
        devices.close()
        raise
    return SimBench(devices, camera, operator, state)


__all__ = ["ACTIONS", "BenchState", "SimBench", "SimOperator", "make_sim_bench"]
