"""The bench a capture runs on: the simulated bench (`sim.bench`) or the real one (drivers on
their ports, a camera, the person at the bench asked on the terminal), and what one raw frame
takes on disk."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import ClassVar

from capture import Bench
from rig.bench import open_devices
from rig.devices.cameras import open_camera
from rig.errors import ConfigError, RigError
from sim.bench import make_sim_bench
from sim.scene import load_scene

DNG_OVERHEAD = 8192  # bytes of tags and header beside the 16-bit mosaic (pidng writes ~1 KiB)


class TerminalOperator:
    """rig.devices.roles.Operator for a real bench: asks the person at the bench on the terminal."""

    TEXT: ClassVar[dict[str, str]] = {
        "show-board": "place the calibration board in pose {view}",
        "hide-board": "take the calibration board away",
        "environment-on": "turn the environment lighting on",
        "environment-off": "turn the environment lighting off",
    }

    def request(self, action: str, **details: object) -> None:
        if action not in self.TEXT:
            raise ConfigError(f"operator: unknown request {action!r}; known: {sorted(self.TEXT)}")
        if not sys.stdin.isatty():
            raise ConfigError(
                f"operator: the plan needs someone to {self.TEXT[action].format(**details)}, "
                "but there is no terminal to ask"
            )
        print(f"operator: {self.TEXT[action].format(**details)}, then press Enter", file=sys.stderr)
        sys.stdin.readline()


class _OpenBench:
    """The bench for a capture and what closes it."""

    def __init__(
        self, bench: Bench, kind: str, closers, extra: dict, frame_bytes: int, sim_cam,
        settle_sleep=None,
    ):  # fmt: skip
        self.bench, self.kind, self.closers, self.extra = bench, kind, closers, extra
        self.frame_bytes, self.sim_camera = frame_bytes, sim_cam
        self.settle_sleep = settle_sleep  # None: wait in real time

    def close(self) -> None:
        for close in reversed(self.closers):
            try:
                close()
            except RigError as exc:  # closing must not hide the capture's own outcome
                print(f"rig capture: warning: {exc}", file=sys.stderr)


def _open_sim(config, seed: int, scene_path: str | None) -> _OpenBench:
    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    sb = make_sim_bench(config=config, scene=scene, seed=seed)
    cam = sb.camera
    bench = Bench(camera=cam, turntable=sb.turntable, lights=sb.lights, operator=sb.operator)
    extra: dict = {}
    sensor = getattr(cam, "sensor", None)
    if sensor is not None:
        extra["sensor"] = {
            "gain_dn_per_e": float(sensor.gain),
            "read_noise_dn": float(sensor.gain * sensor.read_noise_e),
            "black_level": int(sensor.black_level),
            "white_level": int(sensor.white_level),
        }
    width, height = cam.scene.width, cam.scene.height
    # the simulated light stage settles on the simulator's (virtual) clock, like its motion
    return _OpenBench(
        bench, "sim", [sb.close], extra, width * height * 2 + DNG_OVERHEAD, cam,
        settle_sleep=sb.devices.sim.clock.sleep,
    )  # fmt: skip


def _open_real(config, camera_spec: str | None) -> _OpenBench:
    spec = camera_spec or str(config.camera.get("driver", "") or "")
    if not spec:
        raise ConfigError(
            "capture: a real bench needs a camera: pass --camera gphoto2|video:DEV|hotfolder:DIR "
            "or set [camera] driver in rig.toml"
        )
    camera = open_camera(spec, config.camera)
    try:
        devices = open_devices(config, sim=False)
    except BaseException:
        camera.close()
        raise
    bench = Bench(
        camera=camera,
        turntable=devices.turntable,
        lights=devices.lights,
        operator=TerminalOperator(),
    )
    frame_bytes = int(config.camera.get("frame_bytes", 0) or getattr(camera, "frame_bytes", 0))
    return _OpenBench(bench, spec, [devices.close, camera.close], {}, frame_bytes, None)


def sim_frame_bytes(config, scene_path: str | None) -> int:
    """Bytes of one DNG of the simulated camera (a 16-bit mosaic and its tags)."""
    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    return scene.width * scene.height * 2 + DNG_OVERHEAD


def _free_bytes(path: Path) -> int:
    p = path.resolve()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


__all__ = ["DNG_OVERHEAD", "TerminalOperator", "sim_frame_bytes"]
