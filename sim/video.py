"""A video clip of the simulated bench for `rig reconstruct --video` (`rig sim video`).

The default scene (sim/defaults/scene.toml: the object's material, the chrome ball beside it, the
camera) at ``scale`` x its resolution, the object static, lit by a synthetic environment turned
about +Y by ``turn_deg`` per frame (the light a phone sees walking round a still object), each
frame the camera's noise-free radiance (`SimCamera.radiance`: lens blur, no sensor). Written to a
folder with what a user of a real clip supplies beside it:

    video.mkv | video.mp4   the clip: ``linear16`` (lossless FFV1, what rig writes) or ``srgb8``
                            (H.264-class 8-bit sRGB, what a phone or webcam gives)
    normals.exr             the object's world normals, 0 outside and on a ``rim_px`` rim inside
                            the silhouette (a user's mask: there blur mixes in the background)
    camera.json             the camera (rig-camera/1), as `rig calibrate camera` would write it
    probes.json             the chrome ball's centre and radius (rig-probes/1)
    truth/                  the simulator's ground truth (scene.json with the true material)
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from calibrate.camera import CameraModel
from calibrate.io import camera_doc, write_json
from capture.exr import write_exr
from capture.video import write_video
from rig.config import load_config
from rig.errors import ConfigError
from sim.camera import SimCamera
from sim.environments import make_environment
from sim.scene import parse_scene

ENCODINGS = {"linear16": "video.mkv", "srgb8": "video.mp4"}


@dataclass(frozen=True)
class BenchClip:
    """The files `write_bench_clip` wrote, the scene and its ground truth (frame 0)."""

    folder: Path
    video: Path
    normals: Path
    camera: Path
    probes: Path
    scene: object
    truth: dict


def write_bench_clip(
    out: str | Path,
    *,
    frames: int = 6,
    scale: float = 0.35,
    environment: str = "studio",
    turn_deg: float = 60.0,
    encoding: str = "linear16",
    rim_px: int = 3,
    env_height: int = 64,
) -> BenchClip:
    """Render and write the clip (see the module docstring) into folder ``out``."""
    from scipy import ndimage

    if encoding not in ENCODINGS:
        raise ConfigError(f"video encoding {encoding!r} is unknown; valid: {', '.join(ENCODINGS)}")
    if frames < 1 or not 0 < scale <= 1 or rim_px < 0:
        raise ConfigError(
            f"bench clip: frames={frames}, scale={scale}, rim_px={rim_px}; need frames >= 1, "
            "0 < scale <= 1 and rim_px >= 0"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = tomllib.loads(resources.files("sim").joinpath("defaults/scene.toml").read_text())
    cam = data["camera"]
    for k in ("width", "height"):
        cam[k] = int(cam[k] * scale)
    for k in ("fx", "fy", "cx", "cy"):
        cam[k] *= scale
    scene = parse_scene(data, load_config(None).lightstage.led_positions)
    state = SimpleNamespace(
        angle_deg=0.0, levels=np.zeros(len(scene.led_positions)), environment_on=True,
        board_view=None,
    )  # fmt: skip
    base = make_environment(environment, env_height)
    images, truth, camera = [], None, None
    for k in range(frames):
        camera = SimCamera(scene, state, environment=base.rotated_y(np.radians(turn_deg * k)))
        images.append(camera.radiance(state))
        truth = truth or camera.ground_truth(state)
    peak = 1.2 * max(float(i.max()) for i in images)
    video = out / ENCODINGS[encoding]
    if encoding == "linear16":
        write_video(video, images, fps=frames, peak=peak)
    else:  # an auto-exposed 8-bit camera: the brightest value a little under full scale
        write_video(video, [i / peak for i in images], fps=frames, encoding="srgb8")
    mask = ndimage.binary_erosion(truth["masks"]["object"], iterations=rim_px) if rim_px else (
        truth["masks"]["object"]
    )  # fmt: skip
    write_exr(out / "normals.exr", np.where(mask[..., None], truth["normals"], 0.0))
    g = truth["camera"]
    model = CameraModel(g["K"], g["dist"], (g["width"], g["height"]), g["R"], g["t"])
    write_json(out / "camera.json", camera_doc(model, pose_source="assumed"))
    ball = truth["chrome_ball"]
    write_json(out / "probes.json", {"format": "rig-probes/1", "chrome_ball": {
        "center_m": list(map(float, ball["center"])), "radius_m": float(ball["radius"])}})  # fmt: skip
    camera.write_truth(out / "truth")
    return BenchClip(out, video, out / "normals.exr", out / "camera.json", out / "probes.json",
                     scene, truth)  # fmt: skip


__all__ = ["ENCODINGS", "BenchClip", "write_bench_clip"]
