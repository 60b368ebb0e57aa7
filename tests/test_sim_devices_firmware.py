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


class Grbl:
    """A simulated GRBL on an in-process port: ``tx(bytes, wait_s)`` -> everything it says."""

    def __init__(self, boot_s: float = 0.0, **kwargs) -> None:
        self.table = SimTurntable(VirtualClock(), dialect="grbl", boot_s=boot_s, **kwargs)
        self.port = SimConnector(self.table).open()
        self.clock = self.table.clock

    def tx(self, data: bytes = b"", wait_s: float = 0.0) -> bytes:
        if data:
            self.port.write(data)
        self.clock.sleep(wait_s)
        self.port.timeout = 0.0
        out = self.port.read(100_000)
        self.port.timeout = 1.0
        return out

    def later(self, wait_s: float, data: bytes) -> bytes:
        """Wait, then send ``data`` and return what comes back at once."""
        self.clock.sleep(wait_s)
        return self.tx(data)

    def homed(self) -> Grbl:
        self.tx(b"$H\n", 30.0)
        return self


OK = b"ok\r\n"
LOCK = b"[MSG:'$H'|'$X' to unlock]\r\n"
RESET_MSG = b"[MSG:Reset to continue]\r\n"


def test_grbl_boots_silent_then_banner_and_alarm_lock():
    g = Grbl(boot_s=1.0)
    assert g.tx(b"$I\n", 0.5) == b""  # the boot loader: the line is lost
    assert g.tx(b"", 0.6) == GRBL_BANNER + LOCK  # HOMING_INIT_LOCK with $22=1
    assert g.tx(b"?") == b"<Alarm|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n"
    assert g.tx(b"?") == b"<Alarm|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>\r\n"
    assert g.tx(b"G1 X10 F100\n") == b"error:9\r\n"  # G-code locked in alarm
    assert g.tx(b"$X\n") == b"[MSG:Caution: Unlocked]\r\n" + OK
    assert g.tx(b"$I\n") == b"[VER:1.1h.20190830:TT0001]\r\n[OPT:V,15,128]\r\n" + OK


def test_grbl_homing_sets_mpos_to_minus_pulloff_and_answers_status_at_the_end():
    g = Grbl()
    g.tx()
    assert g.tx(b"$H\n?", 1.0) == b""  # homing: the main loop and the status wait
    out = g.tx(b"", 30.0)
    assert out == b"<Home|MPos:-1.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n" + OK
    assert g.table.angle_deg == pytest.approx(0.0) and g.table.homed
    neg = Grbl(grbl_settings={23: 1})
    neg.tx()
    assert neg.tx(b"$H\n", 30.0) == OK
    assert neg.tx(b"?").startswith(b"<Idle|MPos:-361.000,")  # -$130 + $27


def test_grbl_stock_homing_cycle_fails_on_a_table_without_a_z_switch():
    g = Grbl(grbl_options={"homing_cycles": ("Z", "XY")})
    g.tx()
    assert g.tx(b"$H\n", 60.0) == b"ALARM:9\r\n" + OK + GRBL_BANNER + LOCK
    assert Grbl(grbl_settings={22: 0}).tx(b"$H\n") == GRBL_BANNER + b"error:5\r\n"


def test_grbl_feed_hold_decelerates_then_holds_and_resumes():
    g = Grbl().homed()
    g.tx()
    # 90 deg/s after 0.5 s at 180 deg/s^2: from -1, 22.5 + 22.5 deg on at 0.75 s
    assert g.tx(b"G53 G1 X89 F5400\n", 0.75) == OK
    assert g.tx(b"?") == b"<Run|MPos:44.000,0.000,0.000|FS:5400,0|WCO:0.000,0.000,0.000>\r\n"
    g.tx(b"!")  # braking at 180 deg/s^2: 0.25 s later 45 deg/s, 22.5 - 5.625 deg on
    assert g.later(0.25, b"?") == b"<Hold:1|MPos:60.875,0.000,0.000|FS:2700,0|Ov:100,100,100>\r\n"
    assert g.tx(b"~$I\n") == b""  # no resume while decelerating; no line in a hold
    assert g.later(1.0, b"?") == b"<Hold:0|MPos:66.500,0.000,0.000|FS:0,0>\r\n"  # 90^2 / 360
    assert g.tx(b"~") == b"error:8\r\n"  # resumed: the $I line now, refused in Run
    assert g.later(5.0, b"?") == b"<Idle|MPos:89.000,0.000,0.000|FS:0,0>\r\n"
    assert g.table.angle_deg == pytest.approx(90.0)


def test_grbl_reset_in_hold_1_is_a_reset_in_motion_at_hold_0_it_keeps_the_position():
    g = Grbl().homed()
    g.tx(b"G53 G1 X89 F5400\n", 0.75)
    g.tx(b"!", 0.1)
    assert g.tx(b"\x18", 0.1) == b"ALARM:3\r\n"  # then 500 ms (report_alarm_message)
    status = b"<Alarm|MPos:52.100,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n"
    assert g.later(0.5, b"?") == GRBL_BANNER + LOCK + status  # steps killed at 72 deg/s:
    assert not g.table.homed and g.table.angle_deg == pytest.approx(53.1 + 72**2 / 720)
    h = Grbl().homed()
    h.tx(b"G53 G1 X89 F5400\n", 0.75)
    h.tx(b"!", 1.0)
    assert h.tx(b"\x18") == GRBL_BANNER  # at rest in Hold:0: no alarm
    assert h.tx(b"?").startswith(b"<Idle|MPos:66.500,") and h.table.homed
    assert h.table.angle_deg == pytest.approx(67.5)


def test_grbl_soft_limit_alarm_locks_until_reset_and_unlocks_with_x():
    g = Grbl(grbl_settings={20: 1}).homed()
    assert g.tx(b"G53 G1 X10 F5400\n") == b"ALARM:2\r\n"  # outside -$130..0
    assert g.later(0.5, b"") == RESET_MSG
    assert g.tx(b"?$I\n", 0.1) == b""  # the critical lock: not even a status
    assert g.tx(b"\x18") == OK + GRBL_BANNER + LOCK  # the line's ok after the reset
    assert g.tx(b"$X\n") == b"[MSG:Caution: Unlocked]\r\n" + OK
    assert g.tx(b"?").startswith(b"<Idle|MPos:-1.000,")  # position retained
    assert Grbl(grbl_settings={22: 0}).tx(b"$20=1\n") == GRBL_BANNER + b"error:10\r\n"


def test_grbl_hard_limit_alarm_and_the_reset_flag_ignored_before_its_message():
    g = Grbl().homed()
    g.tx(b"G53 G1 X89 F5400\n", 0.5)
    g.table.inject_alarm("LIMIT")
    assert g.tx(b"\x18") == b"ALARM:1\r\n"  # this reset is cleared by the handler
    assert g.later(0.5, b"?") == RESET_MSG  # and the ? is not served in the lock
    assert g.tx(b"\x18") == GRBL_BANNER + LOCK and not g.table.homed


def test_grbl_dollar_commands_while_running():
    g = Grbl().homed()
    g.tx(b"G53 G1 X89 F5400\n", 0.2)
    assert g.tx(b"$I\n") == b"error:8\r\n"
    assert g.tx(b"$$\n") == b"error:8\r\n"
    assert g.tx(b"$#\n") == b"error:8\r\n"
    assert g.tx(b"$G\n") == b"[GC:G1 G54 G17 G21 G90 G94 M5 M9 T0 F5400 S0]\r\n" + OK
    assert g.tx(b"$120=-1\n", 5.0) == b"error:8\r\n"  # settings: Idle or Alarm only
    assert g.tx(b"$120=-1\n") == b"error:4\r\n"


def test_grbl_parser_state_offsets_and_report_masks():
    g = Grbl().homed()
    g.tx(b"?")
    assert g.tx(b"G20 G1 X1 F100\n", 10.0) == OK  # inches: 25.4 deg
    assert g.tx(b"?") == b"<Idle|MPos:25.400,0.000,0.000|FS:0,0|Ov:100,100,100>\r\n"
    assert g.tx(b"G21 G10 L20 P1 X0\n") == OK  # WPos 0 here: G54 X = 25.4
    assert g.tx(b"?") == b"<Idle|MPos:25.400,0.000,0.000|FS:0,0|WCO:25.400,0.000,0.000>\r\n"
    assert g.tx(b"G90 G1 X4.6 F5400\n", 3.0) == OK  # work coordinates: machine 30
    assert g.tx(b"G53 G1 X-1 F5400\n", 3.0) == OK  # machine coordinates ignore it
    assert g.tx(b"$10=0\n$13=1\n?") == OK + OK + b"<Idle|WPos:-1.0394,0.0000,0.0000|FS:0,0>\r\n"
    g.tx(b"\x18")  # a reset keeps G54 (EEPROM), clears G20/G91 and G92
    assert g.tx(b"$G\n") == b"[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0.0 S0]\r\n" + OK


def test_grbl_receive_buffer_holds_128_bytes_in_a_hold():
    g = Grbl()
    g.tx(b"$X\n!")
    g.tx(b"G4P0\n" * 40)  # 200 bytes while the main loop is suspended
    assert g.table.grbl.lost_bytes == 200 - 128
    assert g.tx(b"~", 0.1) == OK * 25  # 25 whole lines fitted; the 26th lost its tail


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
        assert np_positions.shape == (29, 3)
        assert (np_positions == load_config(None).lightstage.led_positions).all()
