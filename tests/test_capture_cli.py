"""`rig capture --dry-run`, `rig process`, `rig session ls|show|verify` through rig.cli.main."""

import numpy as np
import pytest

from capture import Bench, open_capture_session, plan_from_toml, run_plan
from rig.cli import main
from tests.support.cameras import FlatCamera

PLAN = '[[block]]\nname = "b"\nlights = ["off"]\nexposures_s = [0.001, 0.004]\n'


@pytest.fixture
def sessions(tmp_path):
    plan = plan_from_toml(PLAN)
    with open_capture_session(tmp_path, "s1", plan, channels=0) as s:
        run_plan(plan, s, Bench(camera=FlatCamera()), progress=False)
    return tmp_path


def test_dry_run_of_the_default_plan(tmp_path, capsys):
    assert main(["capture", "--session", "d", "--dry-run", "--sessions-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "plan 'default': 162 frames" in out and "all limits checked: ok" in out
    assert "MB a frame" in out and "bench: simulated" in out
    # the disk it needs: 162 frames of the default 800 x 600 16-bit mosaic + the DNG overhead,
    # 71 processed float32 RGB EXRs (12 bytes a pixel) and 5 MB of results
    frame = 800 * 600 * 2 + 8192
    total = 162 * frame + 71 * 6 * frame + 5e6
    assert f"disk: {total / 1e6:.1f} MB for the session ({162 * frame / 1e6:.1f} MB" in out
    assert f"at {frame / 1e6:.2f} MB a frame" in out
    # within 10% of a real default session: 559,812,329 bytes measured (the 162-frame plan of
    # issue 22; the 146-frame plan's was 513,874,591, docs/benchmarks.md)
    assert abs(total / 559_812_329 - 1) < 0.10
    assert "9 turntable moves, 71 light changes, 28 operator requests" in out
    assert list(tmp_path.iterdir()) == []  # a dry run writes nothing


def test_dry_run_reports_a_limit(tmp_path, capsys):
    plan = tmp_path / "p.toml"
    plan.write_text('[[block]]\nname = "a"\nangles_deg = [200]\nlights = ["led:40"]\n')
    args = ["capture", "--session", "d", "--dry-run", "--plan", str(plan)]
    assert main([*args, "--sessions-dir", str(tmp_path)]) == 1
    assert "PROBLEM: light stage: pattern 'led:40' uses LED 40" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--session", "../up"], "session name '../up' is not allowed"),
        (["--session", "s", "--plan", "missing.toml"], "plan missing.toml: no such file"),
    ],
)
def test_user_mistakes_get_one_line_and_no_traceback(tmp_path, capsys, extra, message):
    assert main(["capture", *extra, "--sessions-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_plan_outside_the_limits_moves_nothing(tmp_path, capsys):
    plan = tmp_path / "p.toml"
    plan.write_text('[[block]]\nname = "a"\nangles_deg = [190]\n')
    assert (
        main(["capture", "--session", "s", "--plan", str(plan), "--sessions-dir", str(tmp_path)])
        == 1
    )
    err = capsys.readouterr().err
    assert "turntable: 190 deg is outside the limits [-180, 180] deg" in err
    assert not (tmp_path / "s").exists()


def test_session_ls_show_verify(sessions, capsys):
    d = ["--sessions-dir", str(sessions)]
    assert main(["session", "ls", *d]) == 0
    out = capsys.readouterr().out
    assert "s1" in out and "2/2" in out and "complete" in out
    assert main(["session", "show", "--session", "s1", *d]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 frames committed" in out and "block b: 2 frames" in out
    assert main(["session", "verify", "--session", "s1", *d]) == 0
    assert "session s1: ok (2 frames" in capsys.readouterr().out
    # the old positional form still works, and says what to type instead
    assert main(["session", "verify", "s1", *d]) == 0
    captured = capsys.readouterr()
    assert "session s1: ok (2 frames" in captured.out
    assert "positional session is deprecated; use `rig session verify --session s1`" in captured.err
    assert main(["session", "show", *d]) == 1
    assert "which session? give --session NAME" in capsys.readouterr().err
    frame = sessions / "s1" / "frames" / "b-a0-off-e1.dng"
    frame.write_bytes(frame.read_bytes()[:-1] + b"\x01")
    assert main(["session", "verify", "--session", "s1", *d]) == 1
    captured = capsys.readouterr()
    assert "frames/b-a0-off-e1.dng does not match its sha256" in captured.out
    assert "1 problems" in captured.err
    assert main(["session", "show", "--session", "nope", *d]) == 1
    assert "no such session" in capsys.readouterr().err


def test_process_command(sessions, capsys):
    d = ["--sessions-dir", str(sessions)]
    assert main(["process", "--session", "s1", "--space", "camera", "--no-progress", *d]) == 0
    out = capsys.readouterr()
    assert "processed 1 groups (0 unchanged)" in out.out and "exposure weights" in out.out
    assert "noise-optimal" in out.err  # says why it fell back
    assert (sessions / "s1" / "processed" / "b-a0-off.exr").is_file()
    assert main(["session", "verify", "s1", *d]) == 0


def test_capture_and_process_on_the_simulated_bench_recovers_its_radiance(tmp_path, capsys):
    from test_kill_resume import small_scene

    from capture import read_exr
    from rig.config import load_config
    from sim.camera import SceneState
    from sim.scene import load_scene
    from sim.sensor import SensorModel

    plan = tmp_path / "p.toml"
    plan.write_text(
        '[[block]]\nname = "l"\nlights = ["led:4"]\nexposures_s = [0.0005, 0.004, 0.032]\n'
    )
    scene_path = small_scene(tmp_path)
    d = ["--sessions-dir", str(tmp_path / "s")]
    args = ["capture", "--sim", "--session", "e", "--plan", str(plan), "--scene", str(scene_path)]
    assert main([*args, "--no-progress", *d]) == 0
    assert "captured 3 frames" in capsys.readouterr().out
    root = tmp_path / "s" / "e"
    assert (root / "truth" / "scene.json").is_file()  # the simulator's ground truth beside it
    assert main(["process", "--session", "e", "--space", "sRGB", "--no-progress", *d]) == 0
    img = read_exr(root / "processed" / "l-a0-led04.exr")
    # the truth: the radiance the simulated camera rendered, in the merge's units
    from sim.camera import SimCamera

    config = load_config(None)
    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    levels = tuple(1.0 if k == 4 else 0.0 for k in range(config.lightstage.channels))
    radiance = SimCamera(scene, SceneState()).radiance(SceneState(0.0, levels))
    s = SensorModel()
    truth = radiance * s.gain * s.electrons_per_unit / (s.white_level - s.black_level)
    # smooth, well-lit pixels (away from edges, where demosaicing interpolates across them)
    lum = truth[..., 1]
    smooth = (lum > 0.2 * lum.max()) & (np.abs(np.gradient(lum)[0]) < 0.02 * lum.max())
    smooth &= np.abs(np.gradient(lum)[1]) < 0.02 * lum.max()
    assert smooth.sum() > 200
    rel = np.abs(img[smooth] / truth[smooth] - 1)
    assert np.median(rel) < 0.02


def test_simulated_leds_settle_on_the_simulators_clock(tmp_path, capsys, monkeypatch):
    """A plan's settle_s is waited out on the simulated bench's virtual clock, never in real time
    (the default `sleep` fails the test if the capture calls it)."""
    from test_kill_resume import small_scene

    import rig.pipeline.capture as cc
    from sim.clock import VirtualClock

    plan = tmp_path / "p.toml"
    plan.write_text(
        'settle_s = 600.0\n[[block]]\nname = "l"\nlights = ["led:4", "led:5"]\n'
        "exposures_s = [0.004]\n"
    )
    seen = {}
    real_run_plan = cc.run_plan

    def run_plan(*a, **kw):
        def real_sleep(seconds):
            raise AssertionError(f"the simulated capture slept {seconds} s of real time")

        seen["settle"] = kw["settle_sleep"]
        return real_run_plan(*a, sleep=real_sleep, **kw)

    monkeypatch.setattr(cc, "run_plan", run_plan)
    args = ["capture", "--sim", "--session", "v", "--plan", str(plan), "--no-progress"]
    args += ["--scene", str(small_scene(tmp_path)), "--sessions-dir", str(tmp_path / "s")]
    assert main(args) == 0
    assert "captured 2 frames" in capsys.readouterr().out
    clock = seen["settle"].__self__
    assert isinstance(clock, VirtualClock) and clock.now() >= 2 * 600.0  # two light changes
