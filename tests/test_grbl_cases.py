"""Issue 26: the GRBL driver against GRBL 1.1 as it really behaves, case by case.

Each test runs `rig.devices.grbl.GrblTurntable` against the simulated GRBL 1.1h (`sim.grbl`, on
a virtual clock: instant, no real sleeps) and names the case of the issue it pins; each failed
on the driver before issue 26. "Another program" is bytes written straight into the simulated
firmware (what a second G-code sender on the same board does); "a second process" is a second
driver on the same port sharing this host's record (`GrblHostState`).
"""

from __future__ import annotations

import dataclasses

import pytest

from rig.config import TurntableConfig
from rig.devices.grbl import GrblHostState, GrblTurntable, PositionLost, stop_bytes
from rig.errors import DeviceAlarm
from sim.clock import VirtualClock
from sim.serial_sim import SimConnector
from sim.turntable import SimTurntable

CFG = TurntableConfig(dialect="grbl")


class Bench:
    """A simulated GRBL table, its port, and this host's record of it."""

    def __init__(self, **kwargs) -> None:
        self.table = SimTurntable(VirtualClock(), dialect="grbl", **kwargs)
        self.fw = self.table.grbl
        self.conn = SimConnector(self.table)
        self.state = GrblHostState()
        self.clock = self.table.clock

    def process(self, config: TurntableConfig = CFG, connect: bool = True) -> GrblTurntable:
        """A rig process opening the port (the one before, if any, is closed)."""
        g = GrblTurntable(
            self.conn.open(),
            config,
            clock=self.clock,
            reopen=self.conn.open,
            port="sim",
            state=self.state,
        )
        if connect:
            g.connect()
        return g

    def other_program(self, data: bytes) -> None:
        """Another G-code sender writes ``data``; what GRBL answers goes to that program."""
        while self.table.booting:  # it waits for the banner like any sender
            self.clock.sleep(0.1)
            self.table.update()
        self.fw.receive(data)
        self.table.read_output()


# -- case 1: a lost ok must not put the reply queue behind ----------------------------------------
def test_case1_a_lost_ok_right_after_connect_is_resynchronised_not_counted():
    b = Bench()
    b.process().home()
    b.fw.drop_next(b"ok")  # the first ok after the next connect (its sentinel's G21 G90 line)
    g = b.process()
    for _ in range(3):  # every later command still gets its own reply
        st = g.status()
        assert (st.state, st.homed) == ("IDLE", True)
    assert b.fw.replies_dropped == 1 and g.stray_replies == 0


@pytest.mark.parametrize("retries", [0, 3])
def test_case1_a_lost_move_ok_still_ends_at_the_target_and_is_not_resent(retries):
    b = Bench()
    g = b.process(dataclasses.replace(CFG, retries=retries))
    g.home()
    started = b.table.moves_started
    b.fw.drop_next(b"ok")  # the move line's ok
    assert g.move_to(90.0) == pytest.approx(90.0)
    assert b.table.angle_deg == pytest.approx(90.0, abs=g.tolerance_deg)
    assert b.table.moves_started == started + 1  # GRBL's state told it runs: not sent again
    assert g.move_to(-30.0) == pytest.approx(-30.0)  # and the next exchange is in step
    assert g.position() == pytest.approx(b.table.angle_deg, abs=g.tolerance_deg)
    assert g.lost_replies >= 1 and g.stray_replies == 0


def test_case1_lost_replies_of_queries_and_the_token_are_asked_again():
    b = Bench()
    g = b.process()
    for prefix in (b"ok", b"[G92:", b"ok"):  # $H's ok, the $# answer, the G92 line's ok
        b.fw.drop_next(prefix)
    g.home()
    assert b.fw.homings == 1 and g.status().homed
    assert g.move_to(45.0) == pytest.approx(45.0)


# -- case 2: $13=1 reports inches ----------------------------------------------------------------
def test_case2_inches_positions_feeds_and_the_sentinel():
    b = Bench(grbl_settings={13: 1})
    g = b.process()
    g.home()
    assert g.position() == 0.0  # MPos -0.0394 in is -1.000 mm, snapped to the 1/80-deg step
    assert g.move_to(90.0) == 90.0
    b.other_program(b"G20\n")  # another program leaves the parser in inches
    g._dirty = True  # (as after any timeout) the sentinel's F comes back in inch/min
    assert g.move_to(-45.0) == -45.0 and b.table.angle_deg == pytest.approx(-45.0)
    g2 = b.process()  # a second process reads the token in inches and trusts it
    st = g2.status()
    assert (st.homed, st.position_deg) == (True, -45.0)


# -- case 3: the homing deadline is GRBL's own search, per cycle ---------------------------------
def test_case3_stock_homing_cycles_give_alarm_9_naming_the_z_cycle_and_the_fix():
    """Stock config.h homes Z first; $112 = 500 caps the Z search (1.5 x $132 = 300 at 500/min
    = 36 s + the ramp): GRBL's ALARM:9 comes before rig's deadline and rig names the cycle."""
    b = Bench(grbl_options={"homing_cycles": ("Z", "XY")})
    g = b.process()
    t0 = b.clock.now()
    with pytest.raises(DeviceAlarm) as err:
        g.home()
    msg = str(err.value)
    assert "ALARM:9" in msg and "homing cycle 0 searching Z" in msg
    assert "1.5 x $132 = 300 at 500/min" in msg
    assert "HOMING_CYCLE_0 to (1<<X_AXIS)" in msg and "HOMING_SINGLE_AXIS_COMMANDS" in msg
    assert 36.0 < b.clock.now() - t0 < 40.0
    assert b.fw.homings == 1 and g.homings_sent == 1  # never sent again, never reset by rig
    assert not g.status().homed


def test_case3_single_axis_commands_home_x_alone():
    b = Bench(grbl_options={"homing_cycles": ("Z", "XY"), "single_axis_commands": True})
    g = b.process()
    g.home()
    assert g.status().homed and b.table.angle_deg == pytest.approx(0.0)


def test_case3_the_deadline_covers_a_search_capped_by_the_max_rate():
    """$25 = 3600 but $110 = 600 deg/min: the X search runs at 600 (planner cap), 32 s."""
    b = Bench(grbl_settings={110: 600.0}, speed_deg_s=10.0)
    g = b.process(dataclasses.replace(CFG, speed_deg_s=10.0))
    t0 = b.clock.now()
    g.home()
    assert b.clock.now() - t0 > 30.0 and g.status().homed


# -- case 4: status while another program's move runs --------------------------------------------
def test_case4_status_during_another_programs_move_reports_run_and_never_resets():
    b = Bench()
    b.process().home()
    b.other_program(b"G21 G53 G1 X89 F360\n")  # a 15 s move by another sender
    resets = b.fw.resets
    g = b.process()
    for _ in range(3):
        b.clock.sleep(4.0)
        st = g.status()
        assert st.state == "MOVING" and b.table.moving
        assert st.position_deg == pytest.approx(b.table.angle_deg, abs=g.tolerance_deg)
    assert b.fw.resets == resets and b.fw.alarm is None  # never soft-reset in motion
    b.clock.sleep(5.0)
    st = g.status()  # at rest: identified, token checked
    assert (st.state, st.homed, st.position_deg) == ("IDLE", True, 90.0)


def test_case4_a_move_waits_for_another_programs_move_to_end():
    b = Bench()
    b.process().home()
    b.other_program(b"G21 G53 G1 X89 F360\n")
    g = b.process()
    assert g.move_to(10.0) == 10.0 and b.fw.alarm is None


# -- case 5: Ctrl-C and stop during homing --------------------------------------------------------
def _during_homing(b: Bench, g: GrblTurntable, action) -> None:
    fired = []

    t0 = b.clock.now()

    def hook() -> None:  # 2 s into the search
        if not fired and b.fw.state == "Home" and b.clock.now() > t0 + 2.0:
            fired.append(1)
            action()

    g.idle_hooks.append(hook)


def test_case5_ctrl_c_during_homing_resets_grbl_and_says_so():
    b = Bench(grbl_settings={25: 600.0})  # a 30 s search

    def interrupt() -> None:
        raise KeyboardInterrupt

    g = b.process()
    _during_homing(b, g, interrupt)
    with pytest.raises(KeyboardInterrupt):
        g.home()
    assert (b.fw.state, b.fw.alarm) == ("Alarm", 6) and not b.table.moving
    assert "soft reset (0x18)" in g.abort_note and "NOT homed" in g.abort_note
    assert b.state.homing_by() is None
    g.idle_hooks.clear()
    st = g.status()
    assert (st.state, st.homed) == ("ALARM", False) and g.stray_replies == 0


def test_case5_stop_from_a_second_terminal_during_homing_sends_a_reset():
    b = Bench(grbl_settings={25: 600.0})
    g = b.process()
    lines = []

    def second_terminal() -> None:
        data, line = stop_bytes("sim", b.state)  # what `rig turntable stop` decides
        lines.append(line)
        b.fw.receive(data)  # written through its own, unlocked handle

    _during_homing(b, g, second_terminal)
    with pytest.raises(DeviceAlarm, match=r"homing aborted .* by another process.*ALARM:6"):
        g.home()
    assert "sent a soft reset (0x18)" in lines[0] and "NOT homed" in lines[0]
    assert (b.fw.state, b.fw.alarm) == ("Alarm", 6)
    assert stop_bytes("sim", b.state)[0] == b"!"  # no homing now: the feed hold


def test_case5_stop_in_process_during_homing_aborts_it():
    b = Bench(grbl_settings={25: 600.0})
    g = b.process()
    _during_homing(b, g, g.stop)
    with pytest.raises(DeviceAlarm, match=r"by this process \(stop or Ctrl-C\)"):
        g.home()
    assert b.fw.alarm == 6 and not b.table.homed


# -- case 6: the homed mark cannot be faked -------------------------------------------------------
@pytest.mark.parametrize("g92", [b"G92 Z5\n", b"G92 Z-0.5\n", b"G92 Y-123.45 Z678.9\n"])
def test_case6_g92_and_unlock_from_another_sender_do_not_fake_the_home(g92):
    b = Bench()
    b.other_program(b"$X\n" + g92)  # never homed: unlocked and offset by another program
    g = b.process()
    st = g.status()
    assert (st.state, st.homed) == ("IDLE", False)
    assert "token" in st.note
    with pytest.raises(PositionLost):
        g.move_to(90.0)
    assert b.table.moves_started == 0


def test_case6_a_token_from_before_a_power_loss_is_not_trusted():
    b = Bench()
    b.process().home()
    b.table.reboot()  # power lost: G92 and the position are gone
    b.clock.sleep(2.0)
    b.other_program(b"$X\nG92 Y-1 Z2\n")
    st = b.process().status()
    assert not st.homed and "not this host's token" in st.note


def test_case6_status_says_why_it_trusts_the_home():
    b = Bench()
    b.process().home()
    st = b.process().status()
    assert st.homed and "token this host wrote after $H" in st.note
    assert "GRBL clears them at every reset" in st.note


# -- case 7: costs where it works ------------------------------------------------------------------
def test_case7_a_feed_override_left_at_10_percent_stretches_the_deadline():
    b = Bench()
    g = b.process()
    g.home()
    b.other_program(b"\x92" * 9)  # feed override 100 -> 10 %
    b.other_program(b"?")  # the report showing the change went to the other program
    started = b.table.moves_started
    assert g.move_to(90.0) == pytest.approx(90.0)
    assert b.table.moves_started == started + 1 and g.feed_override == 10.0
    assert g.lost_replies == 0 and g.late_replies == 0


@pytest.mark.parametrize(
    ("left", "settings"),
    [(b"!", {}), (b"$C\n", {}), (b"!", {13: 1})],
    ids=["hold0", "check-mode", "hold0-inches"],
)
def test_case7_hold_0_or_check_mode_left_by_another_program_keeps_the_home(left, settings):
    b = Bench(grbl_settings=settings)
    first = b.process()
    first.home()
    first.move_to(33.0)
    b.other_program(left)
    assert b.fw.status_report().startswith(b"<Hold:0" if left == b"!" else b"<Check")
    st = b.process().status()
    assert (st.state, st.homed, st.position_deg) == ("IDLE", True, 33.0)
    assert "kept across a soft reset at rest" in st.note


def test_case7_a_reset_that_moved_the_table_loses_the_home():
    """The same reset at rest, but the table is not where it was (a reset in motion)."""
    b = Bench()
    first = b.process()
    first.home()
    b.other_program(b"G21 G53 G1 X89 F3600\n")
    b.clock.sleep(0.5)
    b.other_program(b"!")  # a hold mid-move from another program, then its reset in Hold:1
    b.other_program(b"\x18")
    b.clock.sleep(2.0)
    st = b.process().status()
    assert not st.homed and b.fw.alarm == 3


def test_host_state_file_round_trip(tmp_path):
    """The record lives in a file per port (RIG_STATE_DIR); a corrupt file trusts nothing."""
    s = GrblHostState.for_port("/dev/ttyACM0", tmp_path)
    s.update(token=[1.5, -2.25], board="b")
    assert s.path.name == "grbl-dev_ttyACM0.json"
    assert GrblHostState.for_port("/dev/ttyACM0", tmp_path).load()["token"] == [1.5, -2.25]
    s.path.write_text("{", encoding="utf-8")
    assert s.load() == {}


def test_nonces_and_tokens_are_random_by_default():
    b = Bench()
    g1, g2 = b.process(connect=False), b.process(connect=False)
    draws = {next(g1._nonces) for _ in range(20)} | {next(g2._nonces) for _ in range(20)}
    assert len(draws) > 30 and all(1000 <= n < 10000 for n in draws)
    assert next(g1._tokens) != next(g2._tokens)
