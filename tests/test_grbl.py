"""The GRBL turntable driver against GRBL 1.1h's exact bytes (issue 16, points 1-12).

Transcripts: a `ScriptedPort` holds what the driver must send and what GRBL 1.1h answers (its
replies as report.c / protocol.c / system.c print them: ``ok``, ``error:N``, ``ALARM:N``,
``[MSG:...]``, the banner, status reports). Each test names the issue point it pins; every one of
them failed on the driver before issue 16. Behaviour tests then run the driver against the
simulated GRBL (`sim.grbl`).
"""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from rig.config import TurntableConfig
from rig.devices.grbl import GRBL_ALARMS, GRBL_ERRORS, GrblHostState, GrblTurntable, PositionLost
from rig.devices.link import Stopped
from rig.errors import DeviceAlarm, DeviceError, DeviceTimeout, LimitError
from sim.clock import VirtualClock
from sim.scripted_port import ScriptedPort
from sim.serial_sim import SimConnector
from sim.turntable import SimTurntable

OK = b"ok\r\n"
BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
LOCK = b"[MSG:'$H'|'$X' to unlock]\r\n"
VER = b"[VER:1.1h.20190830:TT1]\r\n[OPT:V,15,128]\r\n" + OK
CFG = TurntableConfig(dialect="grbl")
SETTINGS = {0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0}
SETTINGS |= {20: 0, 21: 0, 22: 1, 23: 0, 24: 360.0, 25: 3600.0, 26: 250, 27: 1.0, 30: 1000.0}
SETTINGS |= {31: 0.0, 32: 0, 100: 80.0, 101: 250.0, 102: 250.0, 110: 5400.0, 111: 500.0}
SETTINGS |= {112: 500.0, 120: 180.0, 121: 10.0, 122: 10.0, 130: 362.0, 131: 200.0, 132: 200.0}
INTS = {0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 32}
TOKEN = (123.45, -678.9)  # what the driver writes after $H (tests inject it; rig draws it)
MARK = b"G21 G92 Y123.45 Z-678.90\n"
G92 = (-123.45, 678.9)  # the G92 offsets GRBL then reports (machine Y/Z 0 - the values)
BOARD = "scripted|1.1h.20190830|TT1"


def dollars(**over: float) -> bytes:
    """``$$`` as report_grbl_settings prints it (uint8 settings bare, floats with 3 decimals)."""
    values = SETTINGS | {int(k[1:]): v for k, v in over.items()}
    lines = [f"${k}={int(v)}" if k in INTS else f"${k}={v:.3f}" for k, v in values.items()]
    return ("\r\n".join(lines) + "\r\n").encode() + OK


def params(g92: tuple[float, float] = (0.0, 0.0), g54x: float = 0.0, inch: bool = False) -> bytes:
    """``$#`` as report_ngc_parameters prints it (G92 Y/Z given in mm)."""
    f = (lambda v: f"{v / 25.4:.4f}") if inch else (lambda v: f"{v:.3f}")
    z3 = ",".join([f(0.0)] * 3)
    rows = [f"[G54:{f(g54x)},{f(0.0)},{f(0.0)}]"] + [f"[G{n}:{z3}]" for n in range(55, 60)]
    rows += [f"[G28:{z3}]", f"[G30:{z3}]"]
    rows += [f"[G92:{f(0.0)},{f(g92[0])},{f(g92[1])}]", f"[TLO:{f(0.0)}]", f"[PRB:{z3}:0]"]
    return ("\r\n".join(rows) + "\r\n").encode() + OK


def st(state: str, mpos: float, tail: str = "", word: str = "MPos") -> bytes:
    return f"<{state}|{word}:{mpos:.3f},0.000,0.000|FS:0,0{tail}>\r\n".encode()


def sentinel(nonce: int, modes: str = "G0 G54 G17 G21 G90 G94", feed: str | None = None) -> list:
    return [
        (f"G21 G90 F{nonce}\n".encode(), OK),
        (b"$G\n", f"[GC:{modes} M5 M9 T0 F{feed or nonce} S0]\r\n".encode() + OK),
    ]


def mark(inch: bool = False) -> list:
    """The homed token: G92 Y/Z written, then read back with ``$#``."""
    return [(MARK, OK), (b"$#\n", params(G92, inch=inch))]


def connect_idle(mpos: float = -1.0, marked: bool = True, **over) -> list:
    """Connecting to an Idle board (homed by an earlier rig process when ``marked``)."""
    return [
        (b"?", st("Idle", mpos)),
        (b"?", st("Idle", mpos)),
        *sentinel(1001),
        (b"$I\n", VER),
        (b"$$\n", dollars(**over)),
        (b"$#\n", params(G92 if marked else (0.0, 0.0))),
        (b"?", st("Idle", mpos)),
    ]


def connect_boot(**over) -> list:
    """Connecting to a board that the port's opening reset: silent ~1 s, then its banner."""
    return [
        (b"?", None),  # lost in the boot loader
        (None, BANNER + LOCK),
        (b"?", st("Alarm", 0.0, "|WCO:0.000,0.000,0.000")),
        (b"?", st("Alarm", 0.0, "|Ov:100,100,100")),
        (b"\x18", BANNER + LOCK),  # at rest: a clean boundary, position kept
        (b"?", st("Alarm", 0.0)),
        (b"$I\n", VER),
        (b"$$\n", dollars(**over)),
        (b"$#\n", params()),
        (b"?", st("Alarm", 0.0)),
    ]


def home(before: bytes = st("Alarm", 0.0)) -> list:
    """``$H`` from a board at rest (its status first), then the homed token."""
    return [(b"?", before), (b"$H\n", OK), (b"?", st("Idle", -1.0)), *mark()]


def host_state(marked: bool = True) -> GrblHostState:
    """This host's record: the token it wrote after an earlier $H on this board."""
    state = GrblHostState()
    if marked:
        state.update(token=list(G92), board=BOARD, homed_at="earlier", wco=list(G92))
    return state


def driver(port, config: TurntableConfig = CFG, state: GrblHostState | None = None, **kw):
    return GrblTurntable(
        port,
        config,
        port="scripted",
        state=state if state is not None else host_state(),
        nonces=itertools.count(1001),
        tokens=itertools.repeat(TOKEN),
        **kw,
    )


def grbl(pairs, config: TurntableConfig = CFG, state=None) -> tuple[GrblTurntable, ScriptedPort]:
    clock = VirtualClock()
    port = ScriptedPort(pairs, clock)
    g = driver(port, config, state, clock=clock)
    g.connect()
    return g, port


# -- connect, home, move -----------------------------------------------------------------------
def test_connect_after_the_boot_silence_home_and_move_exact_bytes():
    """Points 8 (~1 s of boot silence), 9 (MPos after $H is -$27 = home_deg), 5 (G53 G21)."""
    g, port = grbl(
        [
            *connect_boot(),
            *home(),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", st("Run", 10.0)),
            (b"?", st("Idle", 44.0)),
        ]
    )
    assert g.identity.firmware == "1.1h.20190830" and g.identity.serial_number == "TT1"
    g.home()
    assert g.established_deg == 0.0  # MPos -1.000 is home_deg 0
    assert g.move_to(45.0) == 45.0
    port.assert_done()


def test_homed_mark_carries_the_home_across_processes():
    """Point 10: a board homed by an earlier `rig turntable home` (G92 Z mark) stays homed."""
    g, port = grbl([*connect_idle(29.0), (b"?", st("Idle", 29.0))])
    assert g.status().homed
    port.assert_done()
    assert g.established_deg == 30.0
    g2, port2 = grbl([*connect_idle(29.0, marked=False), (b"?", st("Idle", 29.0))])
    with pytest.raises(PositionLost, match="not been homed since its last reset"):
        g2.position()
    port2.assert_done()


def test_moves_are_in_machine_coordinates_whatever_the_work_offsets():
    """Point 5: a G55 with an X offset of 30 and G20 left over do not move the table elsewhere:
    the sentinel sets G21 G90, the move is G53 (machine) in G21 (mm = deg)."""
    pairs = connect_idle(-1.0)
    pairs[2:4] = sentinel(1001, "G0 G55 G17 G21 G90 G94")
    g, port = grbl([*pairs, (b"G21 G53 G1 X1.000 F5400\n", OK), (b"?", st("Idle", 1.0))])
    assert g.move_to(2.0) == 2.0
    port.assert_done()


@pytest.mark.parametrize(
    ("over", "report"),
    [
        ({"_10": 0}, st("Idle", 14.0, "|WCO:30.000,0.000,0.500", word="WPos")),  # WPos + WCO
        ({"_13": 1}, b"<Idle|MPos:1.7323,0.0000,0.0000|FS:0,0>\r\n"),  # inches: 44 / 25.4
    ],
)
def test_status_masks_10_and_13_are_read_and_handled(over, report):
    """Point 6: with $10=0 GRBL reports WPos (MPos = WPos + WCO); with $13=1 inches."""
    pairs = connect_idle(44.0, **{k: v for k, v in over.items()})
    pairs[0] = pairs[1] = pairs[-1] = (b"?", report)
    if "_13" in over:
        pairs[6] = (b"$#\n", params(G92, inch=True))
    g, port = grbl([*pairs, (b"?", report)])
    assert g.position() == pytest.approx(45.0, abs=g.tolerance_deg)
    port.assert_done()


def test_connect_while_the_table_runs_leaves_it_alone_and_identifies_at_rest():
    """Issue 16 point 7, issue 26 case 4: $I is refused (error:8) unless Idle or Alarm, and a
    moving machine is never reset: connect sends nothing but `?`, status reports the move, and
    the board is identified once it is at rest."""
    g, port = grbl([(b"?", st("Run", 10.0))])
    assert g.identity is None
    port.pairs += [(b"?", st("Run", 20.0))]
    assert g.status().state == "MOVING"
    port.pairs += [(b"?", st("Idle", 29.0)), *connect_idle(29.0)[1:], (b"?", st("Idle", 29.0))]
    status = g.status()
    assert g.identity is not None and (status.state, status.homed) == ("IDLE", True)
    assert status.position_deg == 30.0 and "token this host wrote" in status.note
    port.assert_done()


# -- stop and holds ----------------------------------------------------------------------------
def test_stop_waits_for_hold_0_before_the_reset_and_keeps_the_position():
    """Point 1: Hold:1 is still decelerating (a reset then is ALARM:3); only at Hold:0 the
    planner is flushed with 0x18; GRBL comes back Idle at the same MPos and is re-marked."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", st("Run", 5.0)),
            (b"!", None),
            (b"?", st("Hold:1", 9.0)),
            (b"?", st("Hold:1", 11.0)),
            (b"?", st("Hold:0", 11.5)),
            (b"\x18", BANNER),
            (b"?", st("Idle", 11.5)),
            *sentinel(1002),
            *mark(),
        ]
    )
    running = lambda: g._status is not None and g._status.state == "Run"  # noqa: E731
    g.idle_hooks.append(lambda: g.stop() if running() and not g._stop_requested else None)
    with pytest.raises(Stopped, match=r"stopped at 12\.5 deg$"):
        g.move_to(45.0)
    assert g.established_deg is not None and g.status is not None
    port.assert_done()


def test_stop_when_idle_does_not_leave_grbl_in_hold():
    """Point 2: `rig turntable stop` when idle: `!` holds GRBL (its main loop then answers no
    line); stop() completes it with a reset at Hold:0, so the next command is answered."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"!", None),
            (b"?", st("Hold:0", -1.0)),
            (b"\x18", BANNER),
            (b"?", st("Idle", -1.0)),
            *sentinel(1002),
            *mark(),
            (b"?", st("Idle", -1.0)),
        ]
    )
    g.stop()
    assert g.status().state == "IDLE"
    port.assert_done()


def test_a_hold_from_outside_ends_the_move():
    """Point 3: a `!` from another terminal (or the hold button) shows as Hold in our polls."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", st("Hold:0", 20.0)),
            (b"\x18", BANNER),
            (b"?", st("Idle", 20.0)),
            *sentinel(1002),
            *mark(),
        ]
    )
    with pytest.raises(Stopped, match="a feed hold this process did not send"):
        g.move_to(45.0)
    port.assert_done()


# -- alarms ------------------------------------------------------------------------------------
def test_hard_limit_alarm_waits_for_the_message_then_resets():
    """Point 2: after ALARM:1 GRBL prints [MSG:Reset to continue] and answers nothing until
    0x18 (a 0x18 before the message is ignored); the position is lost: no $X, home it."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", b"ALARM:1\r\n"),
            (None, b"[MSG:Reset to continue]\r\n"),
            (b"\x18", BANNER + LOCK),
        ]
    )
    with pytest.raises(DeviceAlarm, match=r"ALARM:1 .*hard limit.* home"):
        g.move_to(45.0)
    assert not g._homed
    with pytest.raises(DeviceError, match="home it first"):
        g.move_to(10.0)  # nothing sent: the home is gone
    port.assert_done()


def test_soft_limit_alarm_is_unlocked_with_dollar_x_position_kept():
    """Point 2: ALARM:2 (soft limit) keeps the position (GRBL: "may be safely unlocked"): the
    line's ok comes after the reset, then $X ([MSG:Caution: Unlocked]) and the mark again."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", b"ALARM:2\r\n[MSG:Reset to continue]\r\n"),
            (b"\x18", OK + BANNER + LOCK),
            (b"?", st("Alarm", -1.0)),
            (b"$X\n", b"[MSG:Caution: Unlocked]\r\n" + OK),
            *mark(),
        ]
    )
    with pytest.raises(LimitError, match="exceeds GRBL's soft limits"):
        g.move_to(45.0)
    assert g._homed
    port.assert_done()


def test_homing_disabled_is_said_without_sending_dollar_h():
    """Point 2: with $22=0, $H gives error:5: the driver says so and what to set."""
    g, port = grbl(connect_idle(0.0, marked=False, _22=0))
    with pytest.raises(DeviceError, match=r"homing is disabled on this GRBL \(\$22=0\)"):
        g.home()
    port.assert_done()


def test_homing_fail_alarm_9_names_the_one_axis_homing_cycle():
    """Point 9: stock GRBL homes Z first; a table with only an X switch gets ALARM:9, then the
    cycle's ok and a reset banner."""
    g, port = grbl(
        [
            *connect_boot(),
            (b"?", st("Alarm", 0.0)),
            (b"$H\n", b"ALARM:9\r\n" + OK + BANNER + LOCK),
        ]
    )
    with pytest.raises(DeviceAlarm, match=r"ALARM:9 .* after 0\.0 s: the X search ran out"):
        g.home()
    port.assert_done()


# -- desynchronisation and resets --------------------------------------------------------------
def test_a_late_ok_is_matched_to_its_own_line_after_a_timeout():
    """Point 4: the move line's ok comes late; the move is followed by GRBL's state (not resent:
    it runs), the late ok is matched to its own line, and the next command resynchronises."""
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", None),
            (b"?", st("Run", 30.0)),
            (b"?", OK + st("Idle", 44.0)),  # the late ok of the move line, then the report
            (b"?", st("Idle", 44.0)),
            (b"?", st("Idle", 44.0)),
            *sentinel(1002),
            (b"?", st("Idle", 44.0)),
        ]
    )
    assert g.move_to(45.0) == 45.0
    assert g.position() == 45.0
    assert g.late_replies == 1 and g.stray_replies == 0
    assert port.written.count(b"G1 X44") == 1
    port.assert_done()


def test_an_unexpected_reset_clears_the_home_and_status_never_moves():
    """Point 8: a reset banner out of the blue: status says not homed (no $H, no move), and a
    move is refused instead of being repeated in GRBL's new origin."""
    g, port = grbl([*connect_idle(29.0), (b"?", BANNER + LOCK + st("Alarm", 0.0))])
    status = g.status()
    assert (status.state, status.homed) == ("ALARM", False)
    with pytest.raises(DeviceAlarm, match="in alarm; home it first"):
        g.move_to(10.0)
    port.assert_done()


def test_a_reset_mid_move_when_homed_rehomes_and_repeats_the_absolute_move():
    g, port = grbl(
        [
            *connect_idle(-1.0),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", b"ALARM:3\r\n" + BANNER + LOCK + st("Alarm", 12.0)),
            (b"?", st("Alarm", 12.0)),
            (b"?", st("Alarm", 12.0)),
            (b"\x18", BANNER + LOCK),
            (b"?", st("Alarm", 12.0)),
            *home(),
            (b"G21 G53 G1 X44.000 F5400\n", OK),
            (b"?", st("Idle", 44.0)),
        ]
    )
    assert g.move_to(45.0) == 45.0
    assert g.resets_seen == 1
    port.assert_done()


def test_a_lost_status_report_is_asked_again_with_retries():
    """Point 12: retries are used (a `?` whose report was lost is resent)."""
    g, port = grbl([*connect_idle(29.0), (b"?", None), (b"?", st("Idle", 29.0))])
    assert g.position() == 30.0
    port.assert_done()
    g0, port0 = grbl([*connect_idle(29.0), (b"?", None)], dataclasses.replace(CFG, retries=0))
    with pytest.raises(DeviceTimeout, match="no status report"):
        g0.position()
    port0.assert_done()


# -- settings: travel, tolerance ---------------------------------------------------------------
def test_soft_limit_travel_must_contain_the_configured_limits():
    """Point 9: with $20=1 GRBL's travel is -$130..0; home_deg 0 at MPos -1 allows [-361, 1]."""
    clock = VirtualClock()
    port = ScriptedPort(connect_idle(-1.0, _20=1)[:-2], clock)
    g = driver(port, clock=clock)
    with pytest.raises(DeviceError, match=r"do not fit GRBL's soft-limit travel \[-361, 1\] deg"):
        g.connect()
    port.assert_done()


def test_homing_negative_with_23_maps_the_angle_from_minus_130_plus_27():
    """Point 9: $23=1 homes negative: MPos after $H is -$130 + $27 = -179; 45 deg is MPos -134."""
    cfg = dataclasses.replace(CFG, min_deg=0.0, max_deg=170.0)
    g, port = grbl(
        [
            *connect_idle(-179.0, _23=1, _20=1, _130=180.0),
            (b"G21 G53 G1 X-134.000 F5400\n", OK),
            (b"?", st("Idle", -134.0)),
        ],
        cfg,
    )
    assert g.travel_deg() == (-1.0, 179.0)
    assert g.move_to(45.0) == 45.0
    port.assert_done()


def test_tolerance_is_half_a_step_of_100():
    """Point 11: 3200 steps/rev ($100=8.889): 2 deg lands on a step 0.0245 deg away."""
    g, port = grbl(
        [
            *connect_idle(-1.012, _100=8.889),
            (b"G21 G53 G1 X0.988 F5400\n", OK),
            (b"?", st("Idle", 1.012)),
        ]
    )
    assert g.tolerance_deg == pytest.approx(0.5 / 8.889, abs=1e-6)  # reports snap to steps
    assert g.move_to(2.0) == pytest.approx(2.0245, abs=1e-3)
    port.assert_done()


def test_the_error_and_alarm_tables_are_complete():
    """Point 12: error:1..38 (18, 19 unused) and ALARM:1..10, from GRBL's csv files."""
    assert sorted(GRBL_ERRORS) == [*range(1, 18), *range(20, 39)]
    assert sorted(GRBL_ALARMS) == list(range(1, 11))
    g, port = grbl([*connect_idle(-1.0), (b"G21 G53 G1 X44.000 F5400\n", b"error:22\r\n")])
    with pytest.raises(DeviceError, match=r"refused: error:22 \(feed rate has not yet been set"):
        g.move_to(45.0)
    port.assert_done()


def test_limits_checked_before_sending():
    g, port = grbl(connect_idle(-1.0))
    with pytest.raises(
        LimitError, match=r"turntable: -200 deg is outside the limits \[-180, 180\]"
    ):
        g.move_to(-200.0)
    port.assert_done()


@pytest.mark.parametrize(
    ("reply", "message"),
    [
        (
            b"[VER:0.9j.20160726:]\r\n" + OK,
            "runs GRBL '0.9j.20160726'; this host supports GRBL 1.1",
        ),
        (b"error:3\r\n", r"'\$I' refused: error:3"),
        (OK, "did not answer \\$I like GRBL"),
    ],
)
def test_incompatible_or_unknown_firmware(reply, message):
    clock = VirtualClock()
    port = ScriptedPort([*connect_idle()[:4], (b"$I\n", reply)], clock)
    g = driver(port, clock=clock)
    with pytest.raises(DeviceError, match=message):
        g.connect()
    port.assert_done()


# -- behaviour against the simulated GRBL --------------------------------------------------------
def sim_driver(**kwargs) -> tuple[GrblTurntable, SimTurntable, SimConnector]:
    table = SimTurntable(VirtualClock(), dialect="grbl", **kwargs)
    conn = SimConnector(table)
    g = GrblTurntable(conn.open(), CFG, clock=table.clock, reopen=conn.open, port="sim")
    g.connect()
    return g, table, conn


def test_a_long_homing_search_gets_a_deadline_from_the_settings():
    """Point 9: $25 = 600 deg/min and a switch 324 deg away: a 33 s search (was 15 s)."""
    g, table, _ = sim_driver(grbl_settings={25: 600.0})
    t0 = table.clock.now()
    g.home()
    assert table.clock.now() - t0 > 30.0 and table.angle_deg == pytest.approx(0.0)


def test_stop_from_a_second_driver_while_a_move_runs():
    """Point 3 in-process: a second handle writes only `!`; the running move ends Stopped."""
    g, table, _ = sim_driver()
    g.home()
    other, sent = g.transport, []  # what another process's handle on the tty writes: `!` only

    def hold_from_outside() -> None:
        if not sent and table.angle_deg > 20:
            other.write(b"!")
            sent.append(1)

    g.idle_hooks.append(hold_from_outside)
    with pytest.raises(Stopped):
        g.move_to(170.0)
    assert not table.moving and table.homed and 20 < table.angle_deg < 170
    assert g.position() == pytest.approx(table.angle_deg, abs=g.tolerance_deg)


def test_two_processes_share_the_home_until_a_reset():
    g, table, conn = sim_driver()
    g.home()
    g.move_to(30.0)
    g.close()
    g2 = GrblTurntable(conn.open(), CFG, clock=table.clock, reopen=conn.open, port="sim")
    g2.connect()
    assert g2.position() == pytest.approx(30.0)
    table.reboot()  # power lost
    with pytest.raises((PositionLost, DeviceAlarm)):
        g2.position()
    assert table.angle_deg == pytest.approx(30.0)  # nothing moved


def test_unplugging_loses_the_home_and_nothing_moves():
    g, table, conn = sim_driver()
    g.home()
    g.move_to(30.0)
    started = table.moves_started
    conn.unplug(down_s=0.5)  # replugging reboots the board
    with pytest.raises(PositionLost):
        g.position()
    assert table.moves_started == started and table.angle_deg == pytest.approx(30.0)
    g.home()
    assert g.move_to(30.0) == pytest.approx(30.0)


# -- issue 26, the exact bytes --------------------------------------------------------------------
def test_issue26_case1_a_lost_ok_is_discarded_by_the_sentinel_not_counted():
    """The first ok after connect (the sentinel's G21 G90 line) is lost: the driver waits for
    $G's answer with its own nonce and the ok after it, and every later reply is in step."""
    pairs = connect_idle(29.0)
    pairs[2] = (b"G21 G90 F1001\n", b"")  # its ok never arrives
    g, port = grbl([*pairs, (b"?", st("Idle", 29.0)), (b"?", st("Idle", 29.0))])
    assert g.position() == 30.0 and g.status().homed
    assert g.stray_replies == 0
    port.assert_done()


def test_issue26_case2_inch_reports_and_the_sentinel_feed_in_inch_per_minute():
    """$13=1: reports, $# and $G's F are in inches (F1001 mm/min prints as F39.4); a position
    of 1.1417 in is 29.0 mm, snapped to the step: angle 30.000 exactly."""
    inch = b"<Idle|MPos:1.1417,0.0000,0.0000|FS:0,0>\r\n"
    pairs = [
        (b"?", inch),
        (b"?", inch),
        *sentinel(1001, feed="39.4"),
        (b"$I\n", VER),
        (b"$$\n", dollars(_13=1)),
        (b"$#\n", params(G92, inch=True)),
        (b"?", inch),
    ]
    g, port = grbl([*pairs, (b"?", inch)])
    assert g.position() == 30.0
    g._dirty = True  # a resync: 1002 and 1003 would print as F39.4/39.4 too: the next is 1004
    port.pairs += [(b"?", inch), (b"?", inch), *sentinel(1004, feed="39.5"), (b"?", inch)]
    assert g.status().position_deg == 30.0
    port.assert_done()
