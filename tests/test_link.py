"""The link on real pyserial URLs (loop://, spy://, a pty), exclusive access, and reconnects."""

from __future__ import annotations

import pytest
import serial

from rig.devices.link import Link
from rig.devices.turntable import Turntable
from rig.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from sim.clock import RealClock, VirtualClock
from sim.lightstage import SimLightStage
from sim.scripted_port import ScriptedPort, ref_line
from sim.serial_sim import serve_pty

HELLO = (ref_line("1 HELLO"), ref_line("1 OK rig-turntable 1.0 sim-1.0 TT0001"))
CONNECT = [
    HELLO,
    (ref_line("2 LIMITS?"), ref_line("2 OK -180.000 180.000")),
    (ref_line("3 SPEED 90.000 180.000"), ref_line("3 OK 90.000 180.000")),
    (ref_line("4 STATUS"), ref_line("4 OK IDLE 0.000 1")),
]


def test_loopback_echo_is_not_a_reply():
    link = Link.from_url("loop://", name="turntable", timeout_s=0.05, retries=1)
    with pytest.raises(
        DeviceTimeout, match=r"turntable: no valid reply to HELLO on loop:// after 2"
    ):
        link.hello()
    assert link.stats.stale == 2  # both echoes recognised and ignored
    link.close()


def test_spy_url_traces_the_traffic(capsys):
    # (spy:// with ?file= leaves its file open in pyserial 3.5; the default trace is stderr)
    with serve_pty(SimLightStage(RealClock(), boot_s=0.0)) as server:
        link = Link.from_url(f"spy://{server.path}", name="light stage")
        ident = link.hello()
        link.close()
    assert ident.model == "rig-lightstage"
    text = capsys.readouterr().err
    assert "TX" in text and "RX" in text and "HELLO" in text


def test_socket_url_drives_a_simulated_turntable():
    from rig.config import TurntableConfig
    from sim.serial_sim import TcpServer
    from sim.turntable import SimTurntable

    fast = {"speed_deg_s": 720.0, "accel_deg_s2": 7200.0}
    table = SimTurntable(RealClock(), boot_s=0.0, **fast)
    with TcpServer(table) as server:
        t = Turntable.from_url(server.url, TurntableConfig(**fast))
        try:
            assert t.connect().model == "rig-turntable"
            t.home()
            assert t.move_to(-33.0) == -33.0
            assert table.angle_deg == pytest.approx(-33.0)
        finally:
            t.close()


def test_exclusive_access_to_a_port():
    with serve_pty(SimLightStage(RealClock(), boot_s=0.0)) as server:
        first = Link.from_url(server.path, name="light stage")
        try:
            with pytest.raises(DeviceDisconnected, match=r"light stage: cannot open port .*lock"):
                Link.from_url(server.path, name="light stage")
            assert first.hello().model == "rig-lightstage"
        finally:
            first.close()


def test_disconnect_reopens_rehandshakes_rehomes_then_moves():
    clock = VirtualClock()
    first = ScriptedPort(CONNECT, clock)
    second = ScriptedPort(
        [
            (ref_line("6 HELLO"), ref_line("6 OK rig-turntable 1.0 sim-1.0 TT0001")),
            (ref_line("7 SPEED 90.000 180.000"), ref_line("7 OK 90.000 180.000")),
            (ref_line("8 STATUS"), ref_line("8 OK IDLE 0.000 0")),
            (ref_line("9 HOME"), ref_line("9 BUSY") + ref_line("9 DONE 0.000")),
            (ref_line("10 MOVE 45.000"), ref_line("10 BUSY") + ref_line("10 DONE 45.000")),
        ],
        clock,
    )
    opens = []

    def reopen():
        opens.append(clock.now())
        if len(opens) < 3:  # the first two attempts find no device yet
            raise serial.SerialException("no such device")
        return second

    t = Turntable(Link(first, name="turntable", clock=clock, reopen=reopen))
    t.connect()
    first.unplugged = True
    assert t.move_to(45.0) == 45.0
    first.assert_done()
    second.assert_done()
    assert len(opens) == 3 and t.link.stats.reconnects == 1


def test_reconnect_gives_up_after_its_deadline():
    clock = VirtualClock()
    port = ScriptedPort(CONNECT, clock)

    def reopen():
        raise serial.SerialException("no such device")

    t = Turntable(Link(port, name="turntable", clock=clock, reopen=reopen, reconnect_s=2.0))
    t.connect()
    port.unplugged = True
    with pytest.raises(
        DeviceDisconnected, match=r"turntable: port .* did not come back within 2\.0 s"
    ):
        t.move_to(45.0)


def test_boot_banner_before_the_handshake_is_expected():
    clock = VirtualClock()
    port = ScriptedPort(
        [(None, ref_line("! BOOT rig-turntable 1.0 sim-1.0 TT0001")), (HELLO[0], None), HELLO],
        clock,
    )
    link = Link(port, name="turntable", clock=clock)
    # the HELLO that met the banner is resent at once, not counted as a reboot
    assert link.hello().serial_number == "TT0001"
    port.assert_done()
    assert link.stats.reboots == 0


def test_a_device_that_keeps_rebooting_is_given_up():
    clock = VirtualClock()
    boot = ref_line("! BOOT rig-turntable 1.0 sim-1.0 TT0001")
    pairs = [*CONNECT, (ref_line("5 POS?"), boot)]
    seq = 6
    for _ in range(3):
        pairs.append((ref_line(f"{seq} HELLO"), boot))
        seq += 1
    port = ScriptedPort(pairs, clock)
    t = Turntable(Link(port, name="turntable", clock=clock, retries=2))
    t.connect()
    with pytest.raises(DeviceError, match="turntable: keeps resetting during POS"):
        t.position()
    port.assert_done()
