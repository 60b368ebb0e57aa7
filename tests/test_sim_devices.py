"""Behaviour of the drivers against the simulated devices, the same tests in-process (virtual
clock) and over a pseudo-terminal (the real pyserial path, real clock), plus fault recovery."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from rig.bench import open_devices
from rig.config import load_config
from rig.devices.grbl import GrblTurntable, PositionLost
from rig.devices.lightstage import LightStage
from rig.devices.link import Stopped
from rig.devices.turntable import Turntable
from rig.errors import DeviceAlarm, LimitError
from sim.clock import RealClock
from sim.lightstage import SimLightStage
from sim.serial_sim import serve_pty
from sim.turntable import SimTurntable

FAST = {"speed_deg_s": 720.0, "accel_deg_s2": 7200.0}


def fast_config(dialect: str = "rig", watchdog_s: float = 2.0, retries: int = 3, fast: bool = True):
    cfg = load_config(None)
    speeds = FAST if fast else {}
    return dataclasses.replace(
        cfg,
        turntable=dataclasses.replace(cfg.turntable, dialect=dialect, retries=retries, **speeds),
        lightstage=dataclasses.replace(cfg.lightstage, watchdog_s=watchdog_s, retries=retries),
    )


class Bench:
    """Drivers + the simulated devices behind them, whichever way they are connected."""

    def __init__(
        self, mode: str, dialect: str = "rig", watchdog_s: float = 2.0, fast: bool = True
    ) -> None:
        cfg = fast_config(dialect, watchdog_s, fast=fast)
        self.mode = mode
        self.servers = []
        if mode == "inproc":
            self.devices = open_devices(cfg, sim=True, home=False)
            self.turntable, self.lights = self.devices.turntable, self.devices.lights
            self.sim_table, self.sim_stage = self.devices.sim.turntable, self.devices.sim.lightstage
            self.clock = self.devices.sim.clock
        else:
            self.clock = RealClock()
            self.sim_table = SimTurntable(self.clock, dialect=dialect, **(FAST if fast else {}))
            self.sim_stage = SimLightStage(self.clock, watchdog_s=watchdog_s)
            self.servers = [serve_pty(self.sim_table), serve_pty(self.sim_stage)]
            cls = GrblTurntable if dialect == "grbl" else Turntable
            self.turntable = cls.from_url(self.servers[0].path, cfg.turntable)
            self.lights = LightStage.from_url(self.servers[1].path, cfg.lightstage)
            self.turntable.connect()
            self.lights.connect()
            self.devices = None

    def wait(self, seconds: float) -> None:
        self.clock.sleep(seconds)

    def close(self) -> None:
        if self.devices is not None:
            self.devices.close()
        else:
            self.turntable.close()
            self.lights.close()
        for s in self.servers:
            s.close()


@pytest.fixture(params=["inproc", "pty"])
def bench(request):
    b = Bench(request.param)
    yield b
    b.close()


@pytest.fixture(params=["inproc", "pty"])
def grbl_bench(request, monkeypatch, tmp_path):
    monkeypatch.setenv("RIG_STATE_DIR", str(tmp_path))  # the GRBL driver's host record
    b = Bench(request.param, dialect="grbl")
    yield b
    b.close()


def test_home_and_absolute_moves(bench):
    bench.turntable.home()
    assert bench.sim_table.homed
    for target in (30.0, -120.5, 179.0):
        assert bench.turntable.move_to(target) == pytest.approx(target, abs=1e-3)
        assert bench.sim_table.angle_deg == pytest.approx(target, abs=1e-3)
        assert bench.turntable.position() == pytest.approx(target, abs=1e-3)


def test_move_outside_limits_moves_nothing(bench):
    bench.turntable.home()
    started = bench.sim_table.moves_started
    with pytest.raises(LimitError, match=r"turntable: 181 deg is outside the limits \[-180, 180\]"):
        bench.turntable.move_to(181.0)
    assert bench.sim_table.moves_started == started
    assert bench.sim_table.angle_deg == pytest.approx(0.0, abs=1e-9)


def test_relative_move(bench):
    bench.turntable.home()
    bench.turntable.move_to(10.0)
    assert bench.turntable.move_by(-25.0) == pytest.approx(-15.0, abs=1e-3)
    assert bench.sim_table.angle_deg == pytest.approx(-15.0, abs=1e-3)
    with pytest.raises(LimitError, match="-15 \\+ -170 deg is outside"):
        bench.turntable.move_by(-170.0)


def test_light_patterns_reach_the_stage(bench):
    cfg = load_config(None).lightstage
    bench.lights.pattern("ring:2")
    want = np.zeros(cfg.channels)
    want[list(cfg.rings[2])] = 1.0
    np.testing.assert_array_equal(bench.sim_stage.levels, want)
    bench.lights.set_levels({0: 0.25, 23: 1.0})
    levels = bench.sim_stage.levels
    assert levels[0] == pytest.approx(0.25, abs=1 / 65535) and levels[23] == 1.0
    np.testing.assert_array_equal(bench.lights.read_levels(), levels)
    bench.lights.pattern("front")
    assert set(np.flatnonzero(bench.sim_stage.levels)) == set(cfg.patterns["front"])
    bench.lights.all_off()
    assert not bench.sim_stage.any_on
    with pytest.raises(LimitError, match=r"channel 29 does not exist; channels are 0\.\.28"):
        bench.lights.set_levels({29: 1.0})
    with pytest.raises(LimitError, match=r"level 1\.5 of channel 3 is outside"):
        bench.lights.set_levels({3: 1.5})
    with pytest.raises(LimitError, match="unknown pattern 'sideways'; valid: all, off, led:K"):
        bench.lights.pattern("sideways")


def test_watchdog_turns_leds_off_when_the_host_goes_silent():
    for mode in ("inproc", "pty"):
        b = Bench(mode, watchdog_s=0.3)
        try:
            b.lights.pattern("all")
            assert b.sim_stage.any_on
            b.wait(0.6)
            assert not b.sim_stage.any_on, mode
            assert b.sim_stage.watchdog_trips == 1
        finally:
            b.close()


def test_closing_turns_every_led_off(bench):
    bench.lights.pattern("all")
    bench.lights.close()
    assert not bench.sim_stage.any_on


def test_grbl_home_move_and_limits(grbl_bench):
    g = grbl_bench
    with pytest.raises(DeviceAlarm, match="in alarm; home it first"):
        g.turntable.move_to(10.0)  # GRBL boots locked until $H
    g.turntable.home()
    assert g.turntable.move_to(-45.0) == pytest.approx(-45.0)
    assert g.sim_table.angle_deg == pytest.approx(-45.0)
    with pytest.raises(LimitError, match="200 deg is outside the limits"):
        g.turntable.move_to(200.0)


def test_emergency_stop_over_a_pty():
    b = Bench("pty", fast=False)  # 90 deg/s: the stop lands mid-move even on a busy machine
    try:
        b.turntable.home()
        result = {}

        def move():
            try:
                b.turntable.move_to(-170.0)
            except Stopped as exc:
                result["stopped"] = exc

        th = threading.Thread(target=move)
        th.start()
        while not b.sim_table.moving and th.is_alive():
            time.sleep(0.001)
        b.turntable.stop()
        th.join(5)
        assert "stopped" in result
        where = b.sim_table.angle_deg
        assert -170.0 < where < 0.0
        time.sleep(0.05)
        assert b.sim_table.angle_deg == where  # it stays stopped
        assert b.turntable.position() == pytest.approx(where, abs=1e-3)
    finally:
        b.close()


def test_reboot_mid_move_rehomes_and_lands_on_target():
    b = Bench("inproc")
    try:
        b.turntable.home()
        b.devices.sim.turntable_port.reboot_in(0.1)
        assert b.turntable.move_to(150.0) == pytest.approx(150.0)
        assert b.sim_table.angle_deg == pytest.approx(150.0)
        assert b.sim_table.boots >= 1 and b.sim_table.homed
        assert b.turntable.link.stats.reboots == 1
    finally:
        b.close()


def test_reboot_mid_move_over_a_pty():
    b = Bench("pty")
    try:
        b.turntable.home()
        threading.Timer(0.05, b.servers[0].reboot).start()
        assert b.turntable.move_to(-170.0) == pytest.approx(-170.0)
        assert b.sim_table.angle_deg == pytest.approx(-170.0)
        assert b.sim_table.boots == 1
    finally:
        b.close()


def test_disconnect_reconnects_and_rechecks_state():
    b = Bench("inproc")
    try:
        b.turntable.home()
        b.lights.pattern("led:5")
        b.devices.sim.turntable_port.unplug(down_s=1.5)
        b.devices.sim.lightstage_port.unplug(down_s=0.5)
        assert b.turntable.move_to(90.0) == pytest.approx(90.0)  # replug reboots: re-homed
        assert b.sim_table.angle_deg == pytest.approx(90.0)
        assert b.turntable.link.stats.reconnects == 1
        b.lights.set_levels({6: 1.0})  # the stage rebooted dark: levels restored first
        assert set(np.flatnonzero(b.sim_stage.levels)) == {5, 6}
    finally:
        b.close()


def test_stall_alarm_then_home_clears_it(bench):
    bench.turntable.home()
    bench.sim_table.inject_stall(0.5)
    with pytest.raises(DeviceAlarm, match="alarm STALL"):
        bench.turntable.move_to(100.0)
    assert 0.0 < bench.sim_table.angle_deg < 100.0
    with pytest.raises(DeviceAlarm, match="in alarm STALL"):
        bench.turntable.move_to(10.0)
    bench.turntable.home()
    assert bench.turntable.move_to(10.0) == pytest.approx(10.0)


def test_unprompted_alarm_is_seen_by_the_next_move():
    b = Bench("inproc")
    try:
        b.turntable.home()
        b.sim_table.inject_alarm("LIMIT")
        with pytest.raises(DeviceAlarm, match="in alarm LIMIT; home it to clear"):
            b.turntable.move_to(10.0)
        assert [f.word for f in b.turntable.link.stats.events] == ["ALARM"]
    finally:
        b.close()


def test_byte_faults_never_cause_a_wrong_move_or_wrong_lights():
    from sim.faults import FaultPlan

    # 2% of bytes damaged: a 40-byte exchange fails ~55% of the time, so allow many resends
    cfg = fast_config(retries=20)
    d = open_devices(cfg, sim=True, faults=FaultPlan(drop=0.01, corrupt=0.01, seed=3))
    try:
        rng = np.random.default_rng(0)
        for target in rng.uniform(-180, 180, 60).round(3):
            assert d.turntable.move_to(float(target)) == pytest.approx(target, abs=1e-3)
            assert d.sim.turntable.angle_deg == pytest.approx(target, abs=1e-3)
            d.lights.pattern(f"led:{rng.integers(24)}")
            np.testing.assert_array_equal(d.sim.lightstage.levels, d.lights.levels)
        assert d.sim.turntable_port.faults.corrupted > 0
        assert d.turntable.link.stats.retried > 0 and d.lights.link.stats.retried > 0
    finally:
        d.close()
    assert not d.sim.lightstage.any_on


def test_grbl_board_reset_mid_move_rehomes_and_repeats_the_move():
    b = Bench("inproc", dialect="grbl")
    try:
        b.turntable.home()
        b.devices.sim.turntable_port.reboot_in(0.1)
        assert b.turntable.move_to(120.0) == pytest.approx(120.0)
        assert b.sim_table.angle_deg == pytest.approx(120.0)
        assert b.sim_table.boots == 1 and b.turntable.resets_seen == 1
    finally:
        b.close()


def test_drivers_and_simulated_devices_satisfy_the_roles():
    from rig.devices.roles import Lights, Rotator
    from sim.clock import VirtualClock

    for dialect in ("rig", "grbl"):
        d = open_devices(fast_config(dialect), sim=True)
        try:
            assert isinstance(d.turntable, Rotator) and isinstance(d.lights, Lights)
        finally:
            d.close()
    clock = VirtualClock()
    table, stage = SimTurntable(clock), SimLightStage(clock)
    assert isinstance(table, Rotator) and isinstance(stage, Lights)
    table.home()  # the in-process models obey the roles directly too (no serial)
    assert table.move_to(12.5) == 12.5 and table.angle_deg == 12.5
    stage.pattern("led:2")
    assert stage.levels.tolist() == [0.0, 0.0, 1.0] + [0.0] * 26
    with pytest.raises(LimitError, match="sim turntable: 200 deg is outside"):
        table.move_to(200.0)


def test_grbl_disconnect_loses_the_home_and_a_query_moves_nothing():
    b = Bench("inproc", dialect="grbl")
    try:
        b.turntable.home()
        b.turntable.move_to(30.0)
        started = b.sim_table.moves_started
        b.devices.sim.turntable_port.unplug(down_s=0.5)  # replugging reboots the board
        with pytest.raises(PositionLost, match="home it"):
            b.turntable.position()  # never re-homes or moves on its own (issue 16)
        assert b.sim_table.moves_started == started and not b.sim_table.homed
        assert b.sim_table.angle_deg == pytest.approx(30.0)
        b.turntable.home()
        assert b.turntable.move_to(30.0) == pytest.approx(30.0)
    finally:
        b.close()
