"""Transcript tests of the rig-protocol turntable driver: the exact bytes of every exchange.

Lines are written out literally for the basic exchanges; longer fault scenarios build them with
`sim.scripted_port.ref_line`, a bit-by-bit CRC-16/CCITT-FALSE independent of rig.devices.protocol.
"""

from __future__ import annotations

import pytest

from rig.devices.link import Link, Stopped
from rig.devices.protocol import crc16
from rig.devices.turntable import Turntable
from rig.errors import DeviceAlarm, DeviceError, DeviceTimeout, LimitError
from sim.clock import VirtualClock
from sim.scripted_port import ScriptedPort, ScriptError, ref_crc, ref_line

CONNECT = [
    (b"1 HELLO*7DF0\n", b"1 OK rig-turntable 1.0 sim-1.0 TT0001*44C7\n"),
    (b"2 LIMITS?*4FAD\n", b"2 OK -180.000 180.000*02A0\n"),
    (b"3 SPEED 90.000 180.000*3412\n", b"3 OK 90.000 180.000*FEC2\n"),
    (b"4 STATUS*35C3\n", b"4 OK IDLE 0.000 1*CAB1\n"),
]
MOVE_45 = (b"5 MOVE 45.000*9594\n", b"5 BUSY*CCD3\n5 DONE 45.000*9552\n")


def table(pairs, retries: int = 3) -> tuple[Turntable, ScriptedPort]:
    clock = VirtualClock()
    port = ScriptedPort(pairs, clock)
    link = Link(port, name="turntable", port="scripted", clock=clock, retries=retries)
    t = Turntable(link)
    t.connect()
    return t, port


def test_crc_is_ccitt_false():
    # the published check value of CRC-16/CCITT-FALSE
    assert crc16(b"123456789") == 0x29B1 == ref_crc(b"123456789")
    assert ref_line("5 MOVE 45.000") == MOVE_45[0]


def test_connect_and_absolute_move_exact_bytes():
    t, port = table([*CONNECT, MOVE_45])
    assert t.move_to(45.0) == 45.0
    port.assert_done()
    assert t.link.stats.retried == 0


def test_busy_then_done_home():
    t, port = table(
        [*CONNECT, (b"5 HOME*D31B\n", b"5 BUSY*CCD3\n"), (None, b"5 DONE 0.000*F76B\n")]
    )
    t.home()
    port.assert_done()


def test_garbled_reply_is_resent_with_the_same_sequence_number():
    bad = b"5 BUSY*CCD4\n"  # wrong checksum
    t, port = table([*CONNECT, (MOVE_45[0], bad), MOVE_45])
    assert t.move_to(45.0) == 45.0
    port.assert_done()
    assert t.link.stats.garbled == 1 and t.link.stats.retried == 1


def test_nak_resends_the_line():
    t, port = table([*CONNECT, (MOVE_45[0], b"! NAK*4559\n"), MOVE_45])
    assert t.move_to(45.0) == 45.0
    port.assert_done()
    assert t.link.stats.naks == 1


def test_stale_sequence_number_is_ignored():
    stale = b"4 DONE 0.000*F41E\n"
    t, port = table([*CONNECT, (MOVE_45[0], stale + MOVE_45[1])])
    assert t.move_to(45.0) == 45.0
    port.assert_done()
    assert t.link.stats.stale == 1


def test_no_reply_resends_then_device_replays():
    t, port = table([*CONNECT, (MOVE_45[0], None), MOVE_45])
    assert t.move_to(45.0) == 45.0
    port.assert_done()


def test_lost_done_is_recovered_by_asking_status():
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], b"5 BUSY*CCD3\n"),
            (b"6 STATUS*BA65\n", b"6 OK IDLE 45.000 1*8508\n"),
        ]
    )
    assert t.move_to(45.0) == 45.0
    port.assert_done()


def test_retries_are_bounded():
    silent = (ref_line("5 POS?"), None)
    t, port = table([*CONNECT, silent, silent, silent, silent], retries=3)
    with pytest.raises(DeviceTimeout, match=r"turntable: no valid reply to POS\? .*after 4 tries"):
        t.position()
    port.assert_done()


def test_alarm_mid_move_raises_and_locks():
    t, port = table([*CONNECT, (MOVE_45[0], b"5 BUSY*CCD3\n! ALARM STALL 20.000*BE79\n")])
    with pytest.raises(DeviceAlarm, match=r"alarm STALL 20\.000 during MOVE"):
        t.move_to(45.0)
    port.assert_done()


def test_boot_banner_mid_session_rehomes_then_repeats_the_absolute_move():
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], b"! BOOT rig-turntable 1.0 sim-1.0 TT0001*D8F9\n"),
            (ref_line("6 HELLO"), ref_line("6 OK rig-turntable 1.0 sim-1.0 TT0001")),
            (ref_line("7 SPEED 90.000 180.000"), ref_line("7 OK 90.000 180.000")),
            (ref_line("8 STATUS"), ref_line("8 OK IDLE 0.000 0")),
            (ref_line("9 HOME"), ref_line("9 BUSY") + ref_line("9 DONE 0.000")),
            (ref_line("10 MOVE 45.000"), ref_line("10 BUSY") + ref_line("10 DONE 45.000")),
        ]
    )
    assert t.move_to(45.0) == 45.0
    port.assert_done()
    assert t.link.stats.reboots == 1 and t.link.stats.recovered >= 1


def test_relative_move_is_never_repeated_after_an_unknown_outcome():
    t, port = table(
        [
            *CONNECT,
            (ref_line("5 STATUS"), ref_line("5 OK IDLE 0.000 1")),
            (ref_line("6 MOVEBY 10.000"), None),
            (ref_line("7 STATUS"), ref_line("7 OK IDLE 10.000 1")),
        ]
    )
    with pytest.raises(DeviceError, match=r"never repeated.*; the table is now at 10 deg"):
        t.move_by(10.0)
    port.assert_done()  # exactly one MOVEBY went out, then the state was read back


def test_relative_move_is_resent_after_a_nak():
    t, port = table(
        [
            *CONNECT,
            (ref_line("5 STATUS"), ref_line("5 OK IDLE 0.000 1")),
            (ref_line("6 MOVEBY 10.000"), b"! NAK*4559\n"),
            (ref_line("6 MOVEBY 10.000"), ref_line("6 BUSY") + ref_line("6 DONE 10.000")),
        ]
    )
    assert t.move_by(10.0) == 10.0
    port.assert_done()


def test_relative_move_after_a_reboot_is_refused_not_repeated():
    t, port = table(
        [
            *CONNECT,
            (ref_line("5 STATUS"), ref_line("5 OK IDLE 0.000 1")),
            (ref_line("6 MOVEBY 10.000"), ref_line("! BOOT rig-turntable 1.0 sim-1.0 TT0001")),
            (ref_line("7 HELLO"), ref_line("7 OK rig-turntable 1.0 sim-1.0 TT0001")),
            (ref_line("8 SPEED 90.000 180.000"), ref_line("8 OK 90.000 180.000")),
            (ref_line("9 STATUS"), ref_line("9 OK IDLE 0.000 0")),
            (ref_line("10 HOME"), ref_line("10 BUSY") + ref_line("10 DONE 0.000")),
            (ref_line("11 STATUS"), ref_line("11 OK IDLE 0.000 1")),
        ]
    )
    with pytest.raises(DeviceError, match=r"reset during MOVEBY 10\.000; a relative action"):
        t.move_by(10.0)
    port.assert_done()


def test_move_outside_limits_sends_nothing():
    t, port = table(list(CONNECT))
    with pytest.raises(
        LimitError, match=r"turntable: 190 deg is outside the limits \[-180, 180\] deg"
    ):
        t.move_to(190.0)
    with pytest.raises(LimitError, match="outside the limits"):
        t.move_to(float("nan"))
    port.assert_done()


def test_not_homed_is_one_clear_error():
    unhomed = [*CONNECT[:3], (b"4 STATUS*35C3\n", ref_line("4 OK IDLE 0.000 0"))]
    t, port = table([*unhomed, (MOVE_45[0], b"5 ERR NOTHOMED*E1FD\n")])
    with pytest.raises(
        DeviceError, match=r"cannot move to 45 deg: not homed \(run `rig turntable home`\)"
    ):
        t.move_to(45.0)
    port.assert_done()


def test_lost_home_without_a_banner_is_restored_before_moving():
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], b"5 ERR NOTHOMED*E1FD\n"),  # it rebooted; the BOOT line was lost
            (ref_line("6 SPEED 90.000 180.000"), ref_line("6 OK 90.000 180.000")),
            (ref_line("7 STATUS"), ref_line("7 OK IDLE 0.000 0")),
            (ref_line("8 HOME"), ref_line("8 BUSY") + ref_line("8 DONE 0.000")),
            (ref_line("9 MOVE 45.000"), ref_line("9 BUSY") + ref_line("9 DONE 45.000")),
        ]
    )
    assert t.move_to(45.0) == 45.0
    port.assert_done()


def test_busy_table_is_waited_for_then_the_move_resent():
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], ref_line("5 ERR MOVING")),
            (ref_line("6 STATUS"), ref_line("6 OK MOVING 3.000 1")),
            (ref_line("7 STATUS"), ref_line("7 OK IDLE 5.000 1")),
            (ref_line("8 MOVE 45.000"), ref_line("8 BUSY") + ref_line("8 DONE 45.000")),
        ]
    )
    assert t.move_to(45.0) == 45.0
    port.assert_done()


def test_emergency_stop_is_realtime_bytes_sent_twice():
    stopped = b"! STOPPED 12.500*1C53\n"
    t, port = table([*CONNECT, (b"\x18\x18", stopped), (b"\x18\x18", stopped)])
    t.stop()
    assert port.written.endswith(b"\x18\x18\x18\x18")
    # the STOPPED report is consumed by the next exchange as an unprompted event
    port.pairs.append((ref_line("5 POS?"), ref_line("5 OK 12.500")))
    assert t.position() == 12.5
    port.assert_done()
    assert [f.word for f in t.link.stats.events] == ["STOPPED", "STOPPED"]


def test_spurious_stop_during_an_absolute_move_is_recovered():
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], b"5 BUSY*CCD3\n! STOPPED 12.500*1C53\n"),
            (ref_line("6 MOVE 45.000"), ref_line("6 BUSY") + ref_line("6 DONE 45.000")),
        ]
    )
    assert t.move_to(45.0) == 45.0
    port.assert_done()


def test_requested_stop_ends_the_move():
    stopped = b"! STOPPED 12.500*1C53\n"
    t, port = table(
        [
            *CONNECT,
            (MOVE_45[0], b"5 BUSY*CCD3\n"),
            (b"\x18\x18", stopped),  # the stop, sent while the host waits for DONE
            (b"\x18\x18", stopped),
            (ref_line("6 POS?"), ref_line("6 OK 12.500")),
        ]
    )
    # stop() as another thread would call it mid-move: here from the link's wait loop
    t.idle_hooks.append(lambda: None if t._stop_requested else t.stop())
    with pytest.raises(Stopped, match=r"stopped at 12\.500"):
        t.move_to(45.0)
    assert t.position() == 12.5  # reads the second STOPPED report on the way
    port.assert_done()
    assert [f.word for f in t.link.stats.events] == ["STOPPED", "STOPPED"]


@pytest.mark.parametrize(
    ("hello", "message"),
    [
        (
            b"1 OK rig-lightstage 1.0 sim-1.0 LS0001*7E0B\n",
            "answered as 'rig-lightstage' .*expected a 'rig-turntable'",
        ),
        (
            b"1 OK rig-turntable 2.0 sim-2.0 TT0001*F57A\n",
            "speaks protocol '2.0'; this host speaks 1.x",
        ),
    ],
)
def test_wrong_identity_or_version_is_refused(hello, message):
    clock = VirtualClock()
    port = ScriptedPort([(b"1 HELLO*7DF0\n", hello)], clock)
    t = Turntable(Link(port, name="turntable", port="scripted", clock=clock))
    with pytest.raises(DeviceError, match=message):
        t.connect()
    port.assert_done()


def test_script_catches_unexpected_bytes():
    clock = VirtualClock()
    port = ScriptedPort([(b"1 HELLO*7DF0\n", None)], clock)
    with pytest.raises(ScriptError, match="expected the host to send"):
        port.write(b"1 HELLX")
    port2 = ScriptedPort([(b"1 HELLO*7DF0\n", b"x\n")], clock)
    port2.write(b"1 HELLO*7DF0\n")
    with pytest.raises(ScriptError, match="left unread"):
        port2.assert_done()


def test_err_booted_means_a_missed_reboot_restored_then_resent():
    # the BOOT line was lost; the device refuses everything but HELLO until greeted
    t, port = table(
        [
            *CONNECT,
            (ref_line("5 STATUS"), ref_line("5 OK IDLE 0.000 1")),
            (ref_line("6 MOVEBY 10.000"), ref_line("6 ERR BOOTED")),
            (ref_line("7 HELLO"), ref_line("7 OK rig-turntable 1.0 sim-1.0 TT0001")),
            (ref_line("8 SPEED 90.000 180.000"), ref_line("8 OK 90.000 180.000")),
            (ref_line("9 STATUS"), ref_line("9 OK IDLE 0.000 0")),
            (ref_line("10 HOME"), ref_line("10 BUSY") + ref_line("10 DONE 0.000")),
            # certainly not executed, so even a relative move may go out again
            (ref_line("11 MOVEBY 10.000"), ref_line("11 BUSY") + ref_line("11 DONE 10.000")),
        ]
    )
    assert t.move_by(10.0) == 10.0
    port.assert_done()
    assert t.link.stats.reboots == 1


def test_relative_move_counts_from_where_the_table_comes_to_rest():
    """Soak seed 2, retries = 0: a relative move asked while an earlier move still runs is
    relative to where the table stops, and its limits are checked against that angle."""
    t, port = table(
        [
            *CONNECT,
            (ref_line("5 STATUS"), ref_line("5 OK MOVING 175.000 1")),
            (ref_line("6 STATUS"), ref_line("6 OK IDLE 178.000 1")),
        ]
    )
    with pytest.raises(LimitError, match=r"178 \+ 5 deg is outside the limits"):
        t.move_by(5.0)
    port.assert_done()
