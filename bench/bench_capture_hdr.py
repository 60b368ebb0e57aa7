"""HDR accuracy on the simulated camera against the radiance it rendered, beside OpenCV.

Renders two bench states with sim.camera.SimCamera (the environment "sunny" with the chrome ball
seeing the sun; one LED), exposes each as an 8-stop bracket (5 frames, 2 stops apart) into real
DNG files, and merges the bracket per raw site (no demosaic: the comparison is about HDR only):

- capture.hdr.merge_exposures with each weighting (noise-optimal is the default),
- OpenCV's MergeDebevec on the same frames quantised to 8 bits (OpenCV merges 8-bit images
  only) with a linear response, and noise-optimal on those same 8-bit frames, for fairness,
- each single exposure alone (X / t where it does not clip).

Truth per site: the noise-free signal the simulated sensor expects from SimCamera.radiance
(electrons/s x gain / (white - black)); sites that the longest frame sees at less than 5x the
read noise (10 DN) are left out. Relative error |estimate / truth - 1|, median per decade
of radiance (white levels per second) and per exposure level. Run:

    python bench/bench_capture_hdr.py
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
from pathlib import Path

import cv2
import numpy as np

from capture.hdr import NoiseModel, merge_exposures
from capture.raw import read_mosaic
from sim.camera import SceneState, SimCamera
from sim.scene import load_scene
from sim.sensor import SensorModel

STOPS = 2
N = 5


def bracket(camera: SimCamera, state: SceneState, base_s: float, folder: Path):
    camera.state = state
    times = [base_s * 2 ** (STOPS * k) for k in range(N)]
    xs, sats = [], []
    for k, t in enumerate(times):
        exp = camera.expose(t, folder / f"f{k}.dng")
        raw = read_mosaic(exp.path)
        x, sat = raw.normalised()
        xs.append(x)
        sats.append(sat)
    sensor = camera.sensor
    rad = camera.radiance(state)
    truth = (sensor.expected_dn(rad, 1.0) - sensor.black_level) / (
        sensor.white_level - sensor.black_level
    )
    return np.array(times), np.stack(xs), np.stack(sats), truth


def debevec(xs, times, sats):
    imgs = [
        np.repeat(np.clip(np.rint(x * 255), 0, 255).astype(np.uint8)[..., None], 3, 2) for x in xs
    ]
    lut = np.maximum(np.arange(256, dtype=np.float32), 0.5) / 255.0  # linear response
    response = np.repeat(lut.reshape(256, 1, 1), 3, axis=2)
    out = cv2.createMergeDebevec().process(imgs, times.astype(np.float32), response)
    return out[..., 0].astype(np.float64), [np.rint(x * 255) / 255 for x in xs]


def run(scale_for_env: float) -> str:
    scene = load_scene(None)
    sensor = SensorModel()
    noise = NoiseModel(
        sensor.gain, sensor.gain * sensor.read_noise_e, sensor.white_level - sensor.black_level
    )
    k = len(scene.led_positions)
    one = np.zeros(k)
    one[5] = 1.0
    states = {
        "environment 'sunny' (chrome ball sees the sun)": (
            SceneState(0.0, tuple(np.zeros(k)), True, None), scale_for_env),
        "one LED (led:5)": (SceneState(0.0, tuple(one), False, None), 2.5e-4),
    }  # fmt: skip
    lines = []
    for name, (state, base) in states.items():
        with tempfile.TemporaryDirectory() as tmp:
            cam = SimCamera(scene, state, sensor=sensor, seed=1)
            times, xs, sats, truth = bracket(cam, state, base, Path(tmp))
        # measurable sites: the longest frame expects >= 5x the read noise (10 DN) from them
        read_dn = sensor.gain * sensor.read_noise_e
        scale_dn = sensor.white_level - sensor.black_level
        lit = truth * times[-1] * scale_dn >= 5 * read_dn
        est = {}
        for method in ("noise-optimal", "exposure", "hat", "uniform"):
            est[method] = merge_exposures(
                xs[..., None], times, sats, method=method, noise=noise
            ).radiance[..., 0]
        deb, x8 = debevec(xs, times, sats)
        est["OpenCV MergeDebevec (8-bit)"] = deb
        sat8 = np.stack([x >= 1.0 for x in x8])
        est["noise-optimal (same 8-bit)"] = merge_exposures(
            np.stack(x8)[..., None], times, sat8, method="noise-optimal", noise=noise
        ).radiance[..., 0]
        all_sat = sats.all(axis=0)
        valid = lit & ~all_sat
        decade = np.floor(np.log10(np.where(lit, truth, 1e-30)))
        decades = [d for d in np.unique(decade[valid]) if (valid & (decade == d)).sum() >= 50]
        lines.append(f"\n### {name}\n")
        lines.append(
            f"Bracket {', '.join(f'{t * 1e3:g}' for t in times)} ms ({STOPS} stops apart); "
            f"{valid.sum()} measurable raw sites (>= 10 DN in the longest frame; "
            f"{(~lit).sum()} darker ones left out), {all_sat[lit].sum()} saturated in every frame "
            f"(excluded); radiance spans {truth[valid].min():.3g} .. {truth[valid].max():.3g} "
            "white levels / s.\n"
        )
        head = (
            "| merge | "
            + " | ".join(f"1e{int(d)}..1e{int(d) + 1}" for d in decades)
            + " | all (median / p95) |"
        )
        lines.append("Median relative error per decade of radiance (white levels / s):\n")
        lines.append(head)
        lines.append("|" + "---|" * (len(decades) + 2))
        for method, e in est.items():
            rel = np.abs(e / np.where(lit, truth, 1) - 1)
            cells = [f"{np.median(rel[valid & (decade == d)]) * 100:.2f}%" for d in decades]
            cells.append(
                f"{np.median(rel[valid]) * 100:.2f}% / {np.percentile(rel[valid], 95) * 100:.1f}%"
            )
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("\nPer exposure level: each frame alone (X / t on its unclipped lit sites) vs the "
                     "noise-optimal merge on the same sites:\n")  # fmt: skip
        lines.append("| exposure | sites | single frame median | merged median |")
        lines.append("|---|---|---|---|")
        merged = np.abs(est["noise-optimal"] / np.where(lit, truth, 1) - 1)
        for t, x, sat in zip(times, xs, sats, strict=True):
            use = lit & ~sat & (x > 0)
            single = np.abs(x / t / np.where(lit, truth, 1) - 1)
            lines.append(
                f"| {t * 1e3:g} ms | {use.sum()} | {np.median(single[use]) * 100:.2f}% | "
                f"{np.median(merged[use]) * 100:.2f}% |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--env-base", type=float, default=1.5e-5, help="shortest exposure, environment (s)"
    )
    args = ap.parse_args()
    print(f"{platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(run(args.env_base))


if __name__ == "__main__":
    main()
