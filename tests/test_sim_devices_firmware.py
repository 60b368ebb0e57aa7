"""The simulated firmware itself, byte by byte: reply cache, ERR BOOTED, the ESTOP pair, the
motion profile against its closed form, and the GRBL dialect's realtime bytes."""

from __future__ import annotations

import itertools
import math

import pytest

from rig.devices.protocol import decode_all, encode_frame
from sim.clock import VirtualClock
from sim.lightstage import SimLightStage
from sim.serial_sim import SimConnector
from sim.turntable import GRBL_BANNER, Motion, SimTurntable


def frames(port) -> list[tuple]:
    out = decode_all(port.read_until(b"\n", 10_000) + _drain(port))
    return [(f.seq, f.word, f.args) for f in out]


def _drain(port) -> bytes:
    port.timeout = 0.0
    data = port.read(100_000)
    port.timeout = 1.0
    return data


def greeted(device) -> tuple:
    port = SimConnector(device).open()
    port.timeout = 1.0
    port.read_until(b"\n")  # the BOOT banner
    port.write(encode_frame(1, "HELLO"))
    port.read_until(b"\n")
    return port, device.clock


def test_motion_profile_matches_the_closed_form():
    long = Motion(0.0, 0.0, 180.0, v=90.0, a=180.0)
    assert long.duration == pytest.approx(180 / 90 + 90 / 180)  # d/v + v/a
    assert long.at(0.25) == pytest.approx(0.5 * 180 * 0.25**2)  # accelerating
    assert long.at(1.0) == pytest.approx(22.5 + 90 * 0.5)  # cruising
    assert long.at(long.end) == 180.0 and long.at(99.0) == 180.0
    short = Motion(1.0, 10.0, 0.0, v=90.0, a=180.0)  # too short to cruise: a triangle
    assert short.duration == pytest.approx(2 * math.sqrt(10 / 180))
    assert short.at(1.0 + short.duration / 2) == pytest.approx(5.0)
    ts = [1.0 + short.duration * k / 100 for k in range(101)]
    xs = [short.at(t) for t in ts]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(xs))  # monotone


def test_resent_move_is_answered_from_the_cache_not_executed_twice():
    table = SimTurntable(VirtualClock(), boot_s=0.0)
    port, clock = greeted(table)
    for word, args in (("HOME", ()),):
        port.write(encode_frame(2, word, *args))
        while table.moving:
            clock.sleep(0.1)
    port.reset_input_buffer()
    line = encode_frame(3, "MOVEBY", "10.000")
    port.write(line)
    port.write(line)  # the host did not see the BUSY and resends
    clock.sleep(5.0)
    got = frames(port)
    assert got == [(3, "BUSY", ()), (3, "BUSY", ()), (3, "DONE", ("10.000",))]
    assert sum(f.word == "MOVEBY" for f in table.executed) == 1 and table.replays == 1
    port.write(line)  # after it finished, the cache answers DONE again
    assert frames(port) == [(3, "DONE", ("10.000",))]
    assert table.angle_deg == pytest.approx(10.0)


def test_queries_are_never_answered_from_the_cache():
    stage = SimLightStage(VirtualClock(), boot_s=0.0)
    port, _ = greeted(stage)
    port.write(encode_frame(2, "GET?"))
    assert frames(port) == [(2, "OK", ())]
    stage.set_levels({4: 1.0})
    port.write(encode_frame(2, "GET?"))  # same line again: a fresh answer
    assert frames(port) == [(2, "OK", ("4=65535",))]


def test_after_a_reboot_everything_but_hello_is_err_booted():
    table = SimTurntable(VirtualClock(), boot_s=0.2)
    port, clock = greeted(table)
    table.reboot()
    port.write(encode_frame(2, "POS?"))  # still booting: ignored
    clock.sleep(0.3)
    port.write(encode_frame(3, "POS?"))
    assert frames(port) == [
        (None, "BOOT", ("rig-turntable", "1.0", "sim-1.0", "TT0001")),
        (3, "ERR", ("BOOTED",)),
    ]
    port.write(encode_frame(4, "HELLO"))
    port.write(encode_frame(5, "POS?"))
    assert [f[1] for f in frames(port)] == ["OK", "OK"]


def test_one_can_byte_is_ignored_two_stop():
    table = SimTurntable(VirtualClock(), boot_s=0.0)
    port, clock = greeted(table)
    port.write(encode_frame(2, "HOME"))
    clock.sleep(0.1)
    port.write(b"\x18")  # what a single corrupted byte could produce
    assert table.moving
    port.write(b"\x18")  # the pair, split across writes, still counts
    assert not table.moving
    got = frames(port)
    assert got[-1][1] == "STOPPED" and table.last_estop_at == clock.now()


def test_estop_in_the_middle_of_a_line():
    stage = SimLightStage(VirtualClock(), boot_s=0.0)
    port, _ = greeted(stage)
    stage.set_levels({0: 1.0})
    port.write(b"2 SE\x18\x18T 1=5*0000\n")
    assert not stage.any_on
    assert [f[1] for f in frames(port)] == ["STOPPED", "NAK"]


def test_grbl_realtime_bytes():
    table = SimTurntable(VirtualClock(), dialect="grbl", boot_s=0.0)
    port = SimConnector(table).open()
    clock = table.clock
    assert port.read_until(b"unlock]\r\n") == GRBL_BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"
    port.write(b"G1 X10\n")
    assert port.read_until(b"\n") == b"error:9\r\n"  # locked until homed
    port.write(b"$H\n")
    clock.sleep(2.0)
    assert port.read_until(b"\n") == b"ok\r\n"
    port.write(b"G90 G1 X90 F5400\n")
    assert port.read_until(b"\n") == b"ok\r\n"
    clock.sleep(0.5)
    port.write(b"?")
    assert port.read_until(b"\n").startswith(b"<Run|MPos:")
    port.write(b"!")
    held = table.angle_deg
    clock.sleep(1.0)
    port.write(b"?")
    assert port.read_until(b"\n") == f"<Hold:0|MPos:{held:.3f},0.000,0.000|FS:0,0>\r\n".encode()
    port.write(b"~")
    clock.sleep(3.0)
    port.write(b"?")
    assert port.read_until(b"\n") == b"<Idle|MPos:90.000,0.000,0.000|FS:0,0>\r\n"
    port.write(b"G1 X-90\n")
    port.read_until(b"\n")
    clock.sleep(0.3)
    port.write(b"\x18")  # reset while moving: alarm 3, position lost
    assert port.read_until(b"\n") == b"ALARM:3\r\n"
    assert table.state == "ALARM" and not table.homed


def test_injected_latency_delays_replies_and_a_late_reply_is_resent_for():
    from rig.devices.link import Link
    from sim.faults import FaultPlan

    stage = SimLightStage(VirtualClock(), boot_s=0.0)
    conn = SimConnector(stage, FaultPlan(latency_s=0.1))
    clock = stage.clock
    link = Link(conn.open(), name="light stage", clock=clock, timeout_s=0.25)
    t0 = clock.now()
    link.hello()
    assert clock.now() - t0 == pytest.approx(0.1)  # one reply, 100 ms late
    slow = SimConnector(SimLightStage(VirtualClock(), boot_s=0.0), FaultPlan(latency_s=0.3))
    port = slow.open()
    assert port.read_until(b"\n").startswith(b"! BOOT")  # the banner, 0.3 s late
    link = Link(port, name="light stage", clock=slow.clock, timeout_s=0.25, retries=2)
    ident = link.hello()  # later than the deadline: resent, the late reply still counts
    assert ident.model == "rig-lightstage" and link.stats.retried == 1


def test_led_positions_reach_the_driver():
    from rig.bench import open_devices
    from rig.config import load_config

    with open_devices(sim=True) as d:
        np_positions = d.lights.led_positions
        assert np_positions.shape == (24, 3)
        assert (np_positions == load_config(None).lightstage.led_positions).all()
