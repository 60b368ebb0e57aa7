"""Transcript tests of the GRBL turntable driver (G-code, ok/error:N, ALARM:N, realtime bytes)."""

from __future__ import annotations

import pytest

from rig.config import TurntableConfig
from rig.devices.grbl import GrblTurntable
from rig.devices.link import Stopped
from rig.errors import DeviceAlarm, DeviceError, LimitError
from sim.clock import VirtualClock
from sim.scripted_port import ScriptedPort

OK = b"ok\r\n"
BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
CONNECT = [
    (b"\r\n\r\n", OK + OK),
    (b"$I\n", b"[VER:1.1h.20190825:TT1]\r\n[OPT:V,15,128]\r\n" + OK),
    (b"$110=5400.000\n", OK),
    (b"$120=180.000\n", OK),
]
HOME = (b"$H\n", OK)
G1_45 = (b"G90 G1 X45.000 F5400.0\n", OK)


def status(state: str, deg: float) -> bytes:
    return f"<{state}|MPos:{deg:.3f},0.000,0.000|FS:0,0>\r\n".encode()


def grbl(pairs) -> tuple[GrblTurntable, ScriptedPort]:
    clock = VirtualClock()
    port = ScriptedPort(pairs, clock)
    g = GrblTurntable(port, TurntableConfig(dialect="grbl"), clock=clock, port="scripted")
    g.connect()
    return g, port


def test_connect_home_move_exact_bytes():
    g, port = grbl(
        [*CONNECT, HOME, G1_45, (b"?", status("Run", 10.0)), (b"?", status("Idle", 45.0))]
    )
    assert g.identity.firmware == "1.1h.20190825" and g.identity.serial_number == "TT1"
    g.home()
    assert g.move_to(45.0) == 45.0
    port.assert_done()


def test_limits_checked_before_sending():
    g, port = grbl(list(CONNECT))
    with pytest.raises(
        LimitError, match=r"turntable: -200 deg is outside the limits \[-180, 180\]"
    ):
        g.move_to(-200.0)
    port.assert_done()


def test_error_9_means_locked_by_an_alarm():
    g, port = grbl([*CONNECT, (G1_45[0], b"error:9\r\n")])
    with pytest.raises(DeviceAlarm, match="GRBL is in alarm; home it first"):
        g.move_to(45.0)
    port.assert_done()


def test_other_errors_are_named():
    g, port = grbl([*CONNECT, (G1_45[0], b"error:20\r\n")])
    with pytest.raises(DeviceError, match=r"refused: error:20 \(unsupported or invalid g-code"):
        g.move_to(45.0)
    port.assert_done()


def test_alarm_mid_move():
    g, port = grbl([*CONNECT, HOME, G1_45, (b"?", status("Run", 10.0)), (b"?", b"ALARM:1\r\n")])
    g.home()
    with pytest.raises(DeviceAlarm, match=r"GRBL ALARM:1 \(hard limit triggered\)"):
        g.move_to(45.0)
    port.assert_done()


def test_boot_banner_mid_move_rehomes_and_repeats_the_absolute_move():
    g, port = grbl(
        [
            *CONNECT,
            HOME,
            G1_45,
            (b"?", BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"),
            *CONNECT,
            HOME,
            G1_45,
            (b"?", status("Idle", 45.0)),
        ]
    )
    g.home()
    assert g.move_to(45.0) == 45.0
    assert g.resets_seen == 1
    port.assert_done()


def test_requested_stop_holds_then_resets_the_planner():
    g, port = grbl(
        [
            *CONNECT,
            HOME,
            G1_45,
            (b"?", status("Run", 5.0)),
            (b"!", None),
            (b"?", status("Hold:0", 12.0)),
            (b"\x18", BANNER),
        ]
    )
    g.home()
    g.idle_hooks.append(lambda: None if g._stop_requested else g.stop())
    with pytest.raises(Stopped, match="stopped at 12 deg"):
        g.move_to(45.0)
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
    port = ScriptedPort([CONNECT[0], (b"$I\n", reply)], clock)
    g = GrblTurntable(port, TurntableConfig(dialect="grbl"), clock=clock, port="scripted")
    with pytest.raises(DeviceError, match=message):
        g.connect()
    port.assert_done()
