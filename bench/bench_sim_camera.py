"""Simulated camera: render time per kind of frame, and accuracy of its environment quadrature.

Run by hand: ``python bench/bench_sim_camera.py``. Prints two markdown tables:

1. Wall and CPU time of `SimCamera.radiance` at the default scene size for the frames a capture
   makes (a new turntable angle, another LED at the same angle, the environment, a board view),
   beside the baseline of no geometry caching (a fresh camera per frame, its per-camera ray
   table excluded).
2. The environment shading split (the brightest texels as point lights + the rest downsampled,
   what `SimCamera.shading_lighting` uses) against the plain downsampled map, both against the
   full 128-row map, on the default material over a sphere's normals, per preset.
"""

from __future__ import annotations

import platform
import time

import numpy as np

from reconstruct.envmap import Environment, PointLights
from reconstruct.render import render, render_sphere_normals
from sim.camera import SceneState, SimCamera
from sim.environments import make_environment
from sim.scene import load_scene


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def render_times() -> None:
    sc = load_scene()
    k = len(sc.led_positions)

    def lv(*on):
        x = np.zeros(k)
        x[list(on)] = 1.0
        return tuple(x)

    frames = [
        ("first frame (probe geometry)", SceneState(0.0, lv(4))),
        ("another LED, same angle", SceneState(0.0, lv(5))),
        ("all 24 LEDs, same angle", SceneState(0.0, tuple(np.ones(k)))),
        ("new turntable angle, 1 LED", SceneState(30.0, lv(4))),
        ("environment on", SceneState(30.0, lv(), True)),
        ("board view 3, 2 LEDs", SceneState(0.0, lv(3, 11), False, 3)),
        ("board on turntable at 40 deg", SceneState(40.0, lv(3, 11), False, 12)),
    ]
    cam = SimCamera(sc, SceneState())
    cam._centre_rays()
    print(f"{sc.width}x{sc.height}, {platform.machine()}, python {platform.python_version()}")
    print("| frame | cached wall s | cached CPU s | uncached wall s | uncached CPU s |")
    print("|---|---|---|---|---|")
    for name, st in frames:
        wall, cpu = timed(lambda st=st: cam.radiance(st))
        fresh = SimCamera(sc, SceneState())
        fresh._centre_rays()
        fresh._env = cam._env
        uwall, ucpu = timed(lambda st=st, fresh=fresh: fresh.radiance(st))
        print(f"| {name} | {wall:.2f} | {cpu:.2f} | {uwall:.2f} | {ucpu:.2f} |")


def quadrature_accuracy() -> None:
    brdf = load_scene().brdf()
    n = render_sphere_normals(48).reshape(-1, 3)
    n = n[np.linalg.norm(n, axis=1) > 0.5]
    v = np.array([0.0, 0.0, 1.0])
    print()
    print("| preset | method | median rel. error | 95th pct | max | CPU us / pixel |")
    print("|---|---|---|---|---|---|")
    for name in ("sunny", "sunset", "studio", "overcast"):
        env = make_environment(name, height=128, seed=0)
        ref = render(brdf, n, env, v)
        power = env.weighted.mean(axis=1)
        idx = np.argsort(power)[::-1][:512]
        rest = env.radiance.reshape(-1, 3).copy()
        rest[idx] = 0.0
        split = (Environment(rest.reshape(env.radiance.shape)).downsample(16),
                 PointLights(env.directions[idx], env.weighted[idx]))  # fmt: skip
        for label, parts in (("16-row map", (env.downsample(16),)),
                             ("512 texels + 16-row rest", split)):  # fmt: skip
            out = {}

            def run(parts=parts, out=out):
                out["r"] = sum(render(brdf, n, p, v, dtype=np.float32) for p in parts)

            _, cpu = timed(run)
            e = np.abs(out["r"] - ref).sum(axis=1) / ref.sum(axis=1)
            print(f"| {name} | {label} | {np.median(e):.4f} | {np.percentile(e, 95):.4f} | "
                  f"{e.max():.3f} | {1e6 * cpu / len(n):.0f} |")  # fmt: skip


if __name__ == "__main__":
    render_times()
    quadrature_accuracy()
