"""The documented simulated video fit against the stills session's, under novel lighting.

Both are the default scene's material (sim/defaults/scene.toml): the stills session is what
`rig run --sim --session s1` fitted (its reconstruct/brdf.npz); the video is the clip of
docs/getting-started.md ("A video instead of stills": `rig sim video --out clip` and its
`rig reconstruct --video` line, run here as written), and the same clip as an 8-bit sRGB video
(`--encoding srgb8`, fitted with `--response srgb`). Each fit and the true material are rendered
on a sphere under the report's novel environments (sunny, sunset) and compared unscaled in the
truth's colour space (`reconstruct.metrics.novel_lighting_error`); the per-channel factor is a
diagnostic. Prints a markdown table and the video / stills ratios.

    python bench/bench_video_vs_stills.py --session s1 --sessions-dir sessions --work /tmp/clips
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _machine import machine

from reconstruct.brdf import make_brdf
from reconstruct.brdffile import load_brdf
from reconstruct.metrics import novel_lighting_error
from rig.cli import main as rig
from sim.environments import make_environment

NOVEL = ("sunny", "sunset")
DOC = Path(__file__).resolve().parents[1] / "docs" / "getting-started.md"


def truth_of(scene_json: Path):
    mat = dict(json.loads(scene_json.read_text())["object"]["material"])
    space = mat.pop("colour_space", "linear-sRGB")
    return make_brdf(mat.pop("model"), **mat), space, mat


def documented_commands() -> list[list[str]]:
    text = DOC.read_text("utf-8")
    section = text.split("## A video instead of stills", 1)[1].split("\n## ", 1)[0]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    return [shlex.split(line)[1:] for line in block.splitlines() if line.strip()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--session", required=True, help="a finished `rig run --sim` session")
    p.add_argument("--sessions-dir", default="sessions")
    p.add_argument("--work", default="clips", help="folder for the clips (created)")
    args = p.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    stills = Path(args.sessions_dir) / args.session
    truth, space, mat = truth_of(stills / "truth" / "scene.json")
    fits = {
        "stills session (rig run --sim)": (load_brdf(stills / "reconstruct" / "brdf.npz"), None)
    }
    here = os.getcwd()
    os.chdir(work)
    try:
        t0 = time.perf_counter()
        for cmd in documented_commands():  # the documented lines, as written
            assert rig(cmd) == 0, cmd
        fits["video, linear16 (documented)"] = (load_brdf(Path("clip/brdf.npz")),
                                                time.perf_counter() - t0)  # fmt: skip
        t0 = time.perf_counter()
        assert rig(["sim", "video", "--out", "phone", "--encoding", "srgb8"]) == 0
        assert rig(["reconstruct", "--video", "phone/video.mp4", "--normals", "phone/normals.exr",
                    "--camera", "phone/camera.json", "--probe", "phone/probes.json",
                    "--response", "srgb", "--out", "phone/brdf.npz", "--no-progress"]) == 0  # fmt: skip
        fits["video, srgb8 (--response srgb)"] = (load_brdf(Path("phone/brdf.npz")),
                                                  time.perf_counter() - t0)  # fmt: skip
        _, _, clip_mat = truth_of(Path("clip/truth/scene.json"))
    finally:
        os.chdir(here)
    assert clip_mat == mat, (clip_mat, mat)  # the same material
    envs = {n: make_environment(n, height=32, seed=0) for n in NOVEL}
    print(f"# {machine()}")
    print(f"# truth {truth} in {space}; stills {stills}; clips in {work}")
    print(
        "| fit | frames | novel sunny | novel sunset | channel factor sunny (diagnostic) | wall s |"
    )
    print("|---|---|---|---|---|---|")
    errs = {}
    for name, (fit, wall) in fits.items():
        ne = {n: novel_lighting_error(fit, truth, env, space=space) for n, env in envs.items()}
        errs[name] = ne
        frames = fit.settings.get("input", {}).get("frames_used", "?")
        print(f"| {name} | {frames} | {ne['sunny'].rel_rmse:.2%} | {ne['sunset'].rel_rmse:.2%} | "
              f"{', '.join(f'{f:.3f}' for f in ne['sunny'].channel_factor)} | "
              f"{'' if wall is None else f'{wall:.1f}'} |")  # fmt: skip
    ref = errs["stills session (rig run --sim)"]
    for name, ne in errs.items():
        if name.startswith("video"):
            ratios = [ne[n].rel_rmse / ref[n].rel_rmse for n in NOVEL]
            print(f"# {name} / stills: sunny {ratios[0]:.2f}x, sunset {ratios[1]:.2f}x "
                  f"(target <= 2x)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
