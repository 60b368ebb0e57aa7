"""`rig run`: the steps it chains (argv of each), and what it does not redo on a rerun."""

from __future__ import annotations

import argparse
import os

from rig.commands.run import steps, up_to_date


def _args(**kw) -> argparse.Namespace:
    base = dict(session="s1", sim=True, config=None, plan=None, sessions_dir="/data/sess",
                no_progress=True, redo=False)  # fmt: skip
    return argparse.Namespace(**{**base, **kw})


def test_steps_chain_one_session_through_every_command():
    names = [(n, argv[0]) for n, argv in steps(_args())]
    assert names == [("capture", "capture"), ("process", "process"), ("calibrate", "calibrate"),
                     ("reconstruct", "reconstruct"), ("report", "report")]  # fmt: skip
    for _, argv in steps(_args()):
        i = argv.index("--session")
        assert argv[i + 1] == "s1" and argv[argv.index("--sessions-dir") + 1] == "/data/sess"
    capture = dict(steps(_args()))["capture"]
    assert "--sim" in capture and "--no-progress" in capture
    recon = dict(steps(_args()))["reconstruct"]
    assert recon[recon.index("--out") + 1] == "/data/sess/s1/reconstruct/brdf.npz"


def test_real_bench_passes_config_and_plan_and_no_sim():
    argv = dict(steps(_args(sim=False, config="rig.toml", plan="p.toml")))
    assert "--sim" not in argv["capture"]
    assert argv["capture"][-4:] == ["--config", "rig.toml", "--plan", "p.toml"]
    assert argv["calibrate"][-2:] == ["--config", "rig.toml"]


def _touch(path, t):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    os.utime(path, (t, t))


def test_rerun_skips_only_steps_newer_than_their_inputs(tmp_path):
    root = tmp_path / "s1"
    _touch(root / "processed" / "index.json", 100)
    assert not up_to_date("calibrate", root)  # nothing calibrated yet
    for name in ("camera.json", "lights.json", "probes.json", "environment.exr", "normals.exr"):
        _touch(root / "calibration" / name, 200)
    assert up_to_date("calibrate", root)
    assert not up_to_date("reconstruct", root)
    _touch(root / "reconstruct" / "brdf.npz", 300)
    assert up_to_date("reconstruct", root)
    # a recalibrated light makes the fit stale; newer processed frames make calibration stale
    _touch(root / "calibration" / "lights.json", 400)
    assert not up_to_date("reconstruct", root)
    _touch(root / "processed" / "index.json", 500)
    assert not up_to_date("calibrate", root)
    # capture and process always run: they resume and skip finished work themselves
    assert not up_to_date("capture", root) and not up_to_date("process", root)
