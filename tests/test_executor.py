"""The executor: steps against role fakes, resume, settle, Ctrl-C, a camera that stops answering."""

import os
import signal
import threading

import numpy as np
import pytest

from capture import Bench, open_capture_session, plan_from_toml, run_plan
from rig.devices.roles import Camera, Exposure, Lights, Operator, Rotator
from rig.errors import DeviceTimeout, SessionError
from sim.dng import write_dng

PLAN = """
name = "t"
settle_s = 0.05
[[block]]
name = "cal"
board_views = [1]
angles_deg = [0, 30]
lights = ["all"]
exposures_s = [0.01]
[[block]]
name = "l"
angles_deg = [10]
lights = ["led:0", "leds:1,2"]
exposures_s = [0.01, 0.04]
[[block]]
name = "env"
lights = ["environment"]
exposures_s = [0.002]
"""
FRAMES = 2 + 4 + 1


class Log:
    def __init__(self):
        self.events = []


class FakeTurntable:
    def __init__(self, log):
        self.log, self.angle = log, 0.0

    def home(self):
        self.angle = 0.0

    def move_to(self, angle_deg):
        self.log.events.append(("move", angle_deg))
        self.angle = angle_deg + 0.001  # reached, within tolerance
        return self.angle

    def position(self):
        return self.angle

    def stop(self):
        pass


class FakeLights:
    def __init__(self, log, channels=3):
        self.log, self._channels = log, channels
        self.levels = np.zeros(channels)

    @property
    def channels(self):
        return self._channels

    def set_levels(self, levels):
        self.log.events.append(("lights", tuple(levels[k] for k in sorted(levels))))
        for k, v in levels.items():
            self.levels[k] = v

    def pattern(self, name):
        raise AssertionError("not used")

    def all_off(self):
        self.log.events.append(("off",))
        self.levels[:] = 0


class FakeOperator:
    def __init__(self, log):
        self.log = log

    def request(self, action, **details):
        self.log.events.append(("op", action, *details.values()))


class FakeCamera:
    """Writes a small DNG whose pixels encode the lights; can hang or fail after N frames."""

    def __init__(self, log, lights, *, hang_after=None):
        self.log, self.lights, self.hang_after = log, lights, hang_after
        self.count = 0
        self.release = threading.Event()

    def expose(self, exposure_s, dest):
        if self.hang_after is not None and self.count >= self.hang_after:
            self.release.wait()  # the camera stopped answering
        self.count += 1
        self.log.events.append(("expose", dest.stem.split("~")[0], exposure_s))  # in-flight name
        mosaic = np.full((32, 48), 600 + int(100 * self.lights.levels.sum()), np.uint16)
        write_dng(
            dest,
            mosaic,
            black_level=512,
            white_level=16383,
            color_matrix=np.eye(3),
            as_shot_neutral=np.ones(3),
            exposure_s=exposure_s,
        )
        return Exposure(dest, exposure_s, 1.0, {"n": self.count})

    def close(self):
        pass


def make_bench(**camera_kw):
    log = Log()
    lights = FakeLights(log)
    bench = Bench(
        camera=FakeCamera(log, lights, **camera_kw),
        turntable=FakeTurntable(log),
        lights=lights,
        operator=FakeOperator(log),
    )
    return bench, log


def test_fakes_satisfy_the_roles():
    bench, _ = make_bench()
    assert isinstance(bench.camera, Camera) and isinstance(bench.turntable, Rotator)
    assert isinstance(bench.lights, Lights) and isinstance(bench.operator, Operator)


def test_run_applies_state_settles_and_commits_every_frame(tmp_path):
    plan = plan_from_toml(PLAN)
    bench, log = make_bench()
    sleeps = []
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        report = run_plan(plan, s, bench, progress=False, sleep=sleeps.append)
        assert report.complete and report.taken == FRAMES and not report.interrupted
        assert s.verify().ok
        rec = s.frames["l-a10-leds1_2-e1"].record
        assert rec["lights"] == "leds:1,2" and rec["exposure_s"] == 0.04
        assert rec["angle_reached_deg"] == pytest.approx(10.001) and rec["group"] == "l-a10-leds1_2"
        assert s.frames["env-a0-env-e0"].record["environment"] is True
        assert s.info()["state"] == "complete"
    assert log.events == [
        ("op", "show-board", 1),
        ("move", 0.0),
        ("lights", (1.0, 1.0, 1.0)),
        ("expose", "cal-v01-a0-all-e0", 0.01),
        ("move", 30.0),
        ("expose", "cal-v01-a30-all-e0", 0.01),
        ("op", "hide-board"),
        ("move", 10.0),
        ("lights", (1.0, 0.0, 0.0)),
        ("expose", "l-a10-led00-e0", 0.01),
        ("expose", "l-a10-led00-e1", 0.04),
        ("lights", (0.0, 1.0, 1.0)),
        ("expose", "l-a10-leds1_2-e0", 0.01),
        ("expose", "l-a10-leds1_2-e1", 0.04),
        ("op", "environment-on"),
        ("move", 0.0),
        ("lights", (0.0, 0.0, 0.0)),
        ("expose", "env-a0-env-e0", 0.002),
        ("off",),
    ]
    assert sleeps == [0.05] * 4  # one settle after each light change, before exposing


def test_resume_skips_committed_frames_and_restores_the_state(tmp_path):
    plan = plan_from_toml(PLAN)
    bench, log = make_bench()
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        first = run_plan(plan, s, bench, progress=False, sleep=lambda t: None, stop_after=3)
    assert first.interrupted and first.taken == 3
    bench, log = make_bench()
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        second = run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        assert second.already == 3 and second.taken == FRAMES - 3 and second.complete
        assert s.verify().ok and len(s.frames) == FRAMES
    # the resumed run starts with exactly the state frame 4 needs: no board, 10 deg, led 0
    assert log.events[:4] == [
        ("move", 10.0),
        ("lights", (1.0, 0.0, 0.0)),
        ("expose", "l-a10-led00-e1", 0.04),
        ("lights", (0.0, 1.0, 1.0)),
    ]


def test_a_session_refuses_a_different_plan(tmp_path):
    plan = plan_from_toml(PLAN)
    open_capture_session(tmp_path, "s", plan, channels=3).close()
    other = plan_from_toml(PLAN.replace("0.002", "0.003"))
    with pytest.raises(SessionError, match=r"started with plan 't'.*same plan"):
        open_capture_session(tmp_path, "s", other, channels=3)


def test_camera_that_stops_answering_is_a_clear_error_and_resumable(tmp_path):
    plan = plan_from_toml(PLAN)
    bench, _ = make_bench(hang_after=2)
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        with pytest.raises(DeviceTimeout, match=r"camera: no frame within 0\.2 s"):
            run_plan(plan, s, bench, progress=False, camera_timeout_s=0.2, sleep=lambda t: None)
        assert len(s.frames) == 2 and s.verify().ok
    bench.camera.release.set()  # let the stuck worker thread finish
    assert bench.lights.levels.sum() == 0  # lights switched off on the way out
    bench, _ = make_bench()
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        report = run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        assert report.already == 2 and report.complete and s.verify().ok


def test_sigint_stops_after_the_frame_in_flight(tmp_path):
    plan = plan_from_toml(PLAN)
    bench, _ = make_bench()
    real_expose = bench.camera.expose

    def expose_then_ctrl_c(exposure_s, dest):
        result = real_expose(exposure_s, dest)
        if bench.camera.count == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return result

    bench.camera.expose = expose_then_ctrl_c
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        report = run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        assert report.interrupted and report.taken == 2
        assert list(s.frames) == ["cal-v01-a0-all-e0", "cal-v01-a30-all-e0"]
        assert s.verify().ok
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class VirtualClock:
    """Time that passes only when a fake says so: the executor's split is then exact."""

    def __init__(self):
        self.now, self.sleeps = 0.0, []

    def __call__(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


def _takes(obj, method, clock, seconds):
    """Make ``obj.method`` advance ``clock`` by ``seconds`` each call."""
    real = getattr(obj, method)

    def timed(*a, **kw):
        clock.now += seconds
        return real(*a, **kw)

    setattr(obj, method, timed)


def test_timing_split_adds_up(tmp_path):
    plan = plan_from_toml(PLAN)
    bench, log = make_bench()
    clock = VirtualClock()
    # each kind of work takes its own, distinct time: 1 s a move, 1/4 s a light change, 4 s an
    # operator request (device time), 2 s an exposure (camera), 1/2 s a commit
    _takes(bench.turntable, "move_to", clock, 1.0)
    _takes(bench.lights, "set_levels", clock, 0.25)
    _takes(bench.operator, "request", clock, 4.0)
    _takes(bench.camera, "expose", clock, 2.0)
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        _takes(s, "commit_frame", clock, 0.5)
        r = run_plan(plan, s, bench, progress=False, sleep=clock.sleep, clock=clock)
    kinds = [e[0] for e in log.events]
    device = 1.0 * kinds.count("move") + 0.25 * kinds.count("lights") + 4.0 * kinds.count("op")
    assert (kinds.count("move"), kinds.count("lights"), kinds.count("op")) == (4, 4, 3)
    assert r.device_s == pytest.approx(device + sum(clock.sleeps), abs=1e-12)
    assert r.camera_s == 2.0 * FRAMES and r.commit_s == 0.5 * FRAMES
    assert r.wall_s == pytest.approx(r.device_s + r.camera_s + r.commit_s, abs=1e-12)
    assert r.wall_s == pytest.approx(clock.now, abs=1e-12)


def test_disk_full_mid_capture_is_clear_and_resumable(tmp_path, monkeypatch):
    import errno

    plan = plan_from_toml(PLAN)
    bench, _ = make_bench()
    real_replace = os.replace
    count = {"frames": 0}

    def replace(src, dst):
        if "/frames/" in str(dst):
            count["frames"] += 1
            if count["frames"] == 3:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real_replace(src, dst)

    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        monkeypatch.setattr("capture.session.os.replace", replace)
        with pytest.raises(SessionError, match="disk is full; nothing committed is lost"):
            run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        monkeypatch.undo()
        assert len(s.frames) == 2
    bench, _ = make_bench()
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        report = run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        assert report.already == 2 and report.complete and s.verify().ok


def test_disk_full_while_the_camera_writes_is_clear_and_resumable(tmp_path, monkeypatch):
    """The camera's own DNG write (the biggest write of a frame) hits a full disk half-way."""
    import builtins
    import errno

    plan = plan_from_toml(PLAN)
    bench, _ = make_bench()
    count = {"files": 0}

    class HalfWritten:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    def full_open(path, mode="r", *args, **kw):
        f = builtins.open(path, mode, *args, **kw)
        if "w" in mode:
            count["files"] += 1
            if count["files"] == 3:
                return HalfWritten(f)
        return f

    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        monkeypatch.setattr("sim.dng.open", full_open, raising=False)
        with pytest.raises(SessionError) as info:
            run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        monkeypatch.undo()
        msg = str(info.value)
        assert "cannot write the camera's frame" in msg and "the disk is full" in msg
        assert "nothing committed is lost" in msg and "rig capture --session s" in msg
        assert len(s.frames) == 2 and s.verify().ok
        assert list(s.incoming_dir.iterdir()) == []  # the half-written frame is gone
    bench, _ = make_bench()
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        report = run_plan(plan, s, bench, progress=False, sleep=lambda t: None)
        assert report.already == 2 and report.complete and s.verify(decode=True).ok


def test_video_block_keeps_its_frame_rate(tmp_path):
    plan = plan_from_toml(
        '[[block]]\nname = "v"\nkind = "video"\nrate_hz = 10.0\nframes = 4\n'
        'exposure_s = 0.01\nturntable_deg = [0, 30]\nlights = ["led:0"]\n'
    )
    bench, log = make_bench()
    now = {"t": 100.0}

    def sleep(dt):
        now["t"] += dt

    starts = []
    real_expose = bench.camera.expose

    def expose(exposure_s, dest):
        starts.append(now["t"])
        now["t"] += 0.03  # the camera takes 30 ms
        return real_expose(exposure_s, dest)

    bench.camera.expose = expose
    with open_capture_session(tmp_path, "s", plan, channels=3) as s:
        run_plan(plan, s, bench, progress=False, sleep=sleep, clock=lambda: now["t"])
    assert np.allclose(np.diff(starts), 0.1)  # frames 1/rate apart although each took 30 ms
    assert [e[1] for e in log.events if e[0] == "move"] == [0.0, 10.0, 20.0, 30.0]
