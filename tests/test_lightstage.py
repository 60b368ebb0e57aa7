"""Transcript tests of the light-stage driver, and its named patterns."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rig.config import load_config
from rig.devices.lightstage import LightStage, pattern_levels
from rig.devices.link import Link
from rig.errors import DeviceError, LimitError
from sim.clock import VirtualClock
from sim.scripted_port import ScriptedPort, ref_line

_DEFAULT = load_config(None).lightstage
#: the transcripts below are of a 24-channel stage: the default bench's three rings (its five
#: LEDs behind the object, issue 22, left out)
CONFIG = dataclasses.replace(_DEFAULT, positions_m=_DEFAULT.positions_m[:24],
                             rings=_DEFAULT.rings[:3])  # fmt: skip
CONNECT = [
    (b"1 HELLO*7DF0\n", b"1 OK rig-lightstage 1.0 sim-1.0 LS0001*7E0B\n"),
    (b"2 CH?*690B\n", b"2 OK 24*6A5C\n"),
    (b"3 WATCHDOG 2000*7D0D\n", b"3 OK 2000*7BBD\n"),
    (b"4 OFF*1D5E\n", b"4 OK*0043\n"),
]


def stage(pairs) -> tuple[LightStage, ScriptedPort, VirtualClock]:
    clock = VirtualClock()
    port = ScriptedPort(pairs, clock)
    s = LightStage(Link(port, name="light stage", clock=clock), CONFIG)
    s.connect()
    return s, port, clock


def test_set_levels_exact_bytes():
    s, port, _ = stage([*CONNECT, (b"5 SET 0=65535 5=32768*65AC\n", b"5 OK*76F7\n")])
    s.set_levels({5: 0.5, 0: 1.0})
    port.assert_done()
    assert s.levels[0] == 1.0 and s.levels[5] == 32768 / 65535


def test_patterns_use_the_shortest_command():
    many = np.linspace(0.1, 0.9, 24)
    s, port, _ = stage(
        [
            *CONNECT,
            (ref_line("5 ONLY 3=65535"), ref_line("5 OK")),
            (ref_line("6 FILL 65535"), ref_line("6 OK")),
            (ref_line("7 FILL 0"), ref_line("7 OK")),
            (
                ref_line("8 LEVELS " + " ".join(str(round(v * 65535)) for v in many)),
                ref_line("8 OK"),
            ),
            (ref_line("9 OFF"), ref_line("9 OK")),
        ]
    )
    s.pattern("led:3")
    s.pattern("all")
    s.pattern("off")
    s.set_all(many)
    s.all_off()
    port.assert_done()


def test_large_set_is_split_into_short_lines_and_runs_are_compact():
    duties = [round((c + 1) / 100 * 65535) for c in range(10)]
    pairs = [
        (ref_line("5 SET " + " ".join(f"{c}={duties[c]}" for c in range(8))), ref_line("5 OK")),
        (ref_line("6 SET " + " ".join(f"{c}={duties[c]}" for c in range(8, 10))), ref_line("6 OK")),
        (ref_line("7 SET 0-9=65535"), ref_line("7 OK")),
        (ref_line("8 SET 2=0"), ref_line("8 OK")),
        (ref_line("9 ONLY 8-15=65535"), ref_line("9 OK")),
        (ref_line("10 GET?"), ref_line("10 OK 8-15=65535")),
    ]
    s, port, _ = stage([*CONNECT, *pairs])
    s.set_levels({c: (c + 1) / 100 for c in range(10)})
    s.set_levels(dict.fromkeys(range(10), 1.0))
    s.set_levels({2: 0.0})
    assert np.flatnonzero(s.levels).tolist() == [0, 1, 3, 4, 5, 6, 7, 8, 9]
    s.pattern("ring:1")
    np.testing.assert_array_equal(np.flatnonzero(s.read_levels()), np.arange(8, 16))
    port.assert_done()


def test_runs_round_trip():
    from rig.devices.lightstage import decode_runs, encode_runs

    rng = np.random.default_rng(0)
    for _ in range(50):
        duty = rng.choice([0, 7, 65535], size=24)
        np.testing.assert_array_equal(decode_runs(encode_runs(duty), 24), duty)
    assert encode_runs([0, 9, 9, 9, 0, 5]) == ["1-3=9", "5=5"]
    for bad in ("3", "5-2=1", "0-24=1", "1=65536", "a=1"):
        with pytest.raises(ValueError):
            decode_runs([bad], 24)


def test_device_error_is_quoted():
    s, port, _ = stage([*CONNECT, (b"5 SET 0=65535 5=32768*65AC\n", b"5 ERR RANGE 0 65535*E76B\n")])
    with pytest.raises(DeviceError, match="SET 0=65535 5=32768 refused: 'RANGE 0 65535'"):
        s.set_levels({0: 1.0, 5: 0.5})
    port.assert_done()


def test_keepalive_pings_only_when_due():
    s, port, clock = stage([*CONNECT, (ref_line("5 PING"), ref_line("5 OK"))])
    s.keepalive()  # just talked: nothing sent
    clock.sleep(0.4)
    s.keepalive()  # 0.4 s < 2 s / 4 since the last reply: nothing
    clock.sleep(0.2)
    s.keepalive()  # 0.6 s >= 2 s / 4: one PING
    port.assert_done()


def test_watchdog_alarm_is_recorded_and_the_host_view_follows():
    s, port, _ = stage(
        [
            *CONNECT,
            (ref_line("5 ONLY 3=65535"), ref_line("5 OK")),
            (ref_line("6 GET?"), ref_line("! ALARM WATCHDOG") + ref_line("6 OK")),
        ]
    )
    s.pattern("led:3")
    assert s.read_levels().sum() == 0  # nothing listed: every channel off
    assert s.watchdog_trips == 1 and s.levels.sum() == 0
    port.assert_done()


def test_boot_mid_session_restores_watchdog_and_levels_first():
    s, port, _ = stage(
        [
            *CONNECT,
            (ref_line("5 ONLY 3=65535"), ref_line("5 OK")),
            (ref_line("6 SET 4=65535"), ref_line("! BOOT rig-lightstage 1.0 sim-1.0 LS0001")),
            (ref_line("7 HELLO"), ref_line("7 OK rig-lightstage 1.0 sim-1.0 LS0001")),
            (ref_line("8 WATCHDOG 2000"), ref_line("8 OK 2000")),
            (ref_line("9 ONLY 3=65535"), ref_line("9 OK")),
            (ref_line("10 SET 4=65535"), ref_line("10 OK")),
        ]
    )
    s.pattern("led:3")
    s.set_levels({4: 1.0})
    port.assert_done()
    assert set(np.flatnonzero(s.levels)) == {3, 4}


def test_wrong_channel_count_is_refused():
    clock = VirtualClock()
    port = ScriptedPort(
        [
            (b"1 HELLO*7DF0\n", b"1 OK rig-lightstage 1.0 sim-1.0 LS0001*7E0B\n"),
            (b"2 CH?*690B\n", b"2 OK 16*1F4D\n"),
        ],
        clock,
    )
    s = LightStage(Link(port, name="light stage", clock=clock), CONFIG)
    with pytest.raises(DeviceError, match="the device has 16 channels; the configuration has 24"):
        s.connect()
    port.assert_done()


def test_pattern_levels():
    k, pats, rings = CONFIG.channels, CONFIG.patterns, CONFIG.rings
    np.testing.assert_array_equal(pattern_levels("all", k, pats, rings), np.ones(k))
    np.testing.assert_array_equal(pattern_levels("off", k, pats, rings), np.zeros(k))
    assert np.flatnonzero(pattern_levels("led:7", k, pats, rings)).tolist() == [7]
    assert np.flatnonzero(pattern_levels("leds:1,2,9", k, pats, rings)).tolist() == [1, 2, 9]
    assert np.flatnonzero(pattern_levels("ring:1", k, pats, rings)).tolist() == list(range(8, 16))
    assert np.flatnonzero(pattern_levels("front", k, pats, rings)).tolist() == [
        3,
        4,
        11,
        12,
        19,
        20,
    ]
    for bad, msg in [
        ("led:24", "names LED 24; channels are 0..23"),
        ("ring:3", "rings are 0..2"),
        ("led:1,2", "unknown pattern"),
        ("leds:x", "unknown pattern"),
    ]:
        with pytest.raises(LimitError, match=msg):
            pattern_levels(bad, k, pats, rings)


def test_after_a_failed_command_the_next_set_sends_every_channel():
    s, port, _ = stage(
        [
            *CONNECT,
            (ref_line("5 ONLY 3=65535"), ref_line("5 ERR RANGE 0 65535")),
            (ref_line("6 ONLY 4=65535"), ref_line("6 OK")),
            (ref_line("7 SET 5=65535"), ref_line("7 OK")),
        ]
    )
    with pytest.raises(DeviceError):
        s.pattern("led:3")
    s.set_levels({4: 1.0})  # state unknown: the whole state goes out, as ONLY
    s.set_levels({5: 1.0})  # known again: a partial SET
    port.assert_done()


def test_a_reset_whose_restore_failed_leaves_the_levels_unknown():
    """Soak seed 7, retries = 0: the stage rebooted (every LED off), the HELLO of the recovery
    reached it but its reply was garbled, so the restore never ran; a later single-channel SET
    must not be trusted to leave the others as the host believed them."""
    clock = VirtualClock()
    boot = ref_line("! BOOT rig-lightstage 1.0 sim-1.0 LS0001")
    garbled = b"7 OK rig-lightstage 1.0 sim-1.0 LS0001*0000\n"  # a bad CRC
    port = ScriptedPort(
        [
            *CONNECT,
            (ref_line("5 ONLY 3=65535"), ref_line("5 OK")),
            (ref_line("6 GET?"), boot),
            (ref_line("7 HELLO"), garbled),
            (ref_line("8 ONLY 3-4=65535"), ref_line("8 OK")),
        ],
        clock,
    )
    s = LightStage(Link(port, name="light stage", clock=clock, retries=0), CONFIG)
    s.connect()
    s.pattern("led:3")
    with pytest.raises(DeviceError, match="no valid reply to HELLO"):
        s.read_levels()
    s.set_levels({4: 1.0})  # the whole state goes out again, not "SET 4=65535"
    port.assert_done()
    assert set(np.flatnonzero(s.levels)) == {3, 4}
