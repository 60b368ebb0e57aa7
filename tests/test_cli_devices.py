"""The device commands through rig.cli.main: output, exit codes, one-line errors, nothing moved."""

from __future__ import annotations

import threading
import time

import pytest

from rig.bench import SERVE_STOP
from rig.cli import main
from rig.config import load_config


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_status_sim(capsys):
    code, out, err = run(capsys, "status", "--sim")
    assert code == 0, err
    assert "turntable    idle, 0.000 deg, homed" in out
    assert "light stage  29 channels, 0 on" in out


def test_devices_sim_names_both_devices(capsys):
    code, out, _ = run(capsys, "devices", "--sim")
    assert code == 0
    assert "rig-turntable sim-1.0 (serial TT0001, protocol 1.0)" in out
    assert "rig-lightstage" in out


def test_turntable_move_and_home_sim(capsys):
    code, out, _ = run(capsys, "turntable", "move", "45", "--sim")
    assert (code, out.strip()) == (0, "turntable at 45.000 deg")
    code, out, _ = run(capsys, "turntable", "home", "--sim")
    assert (code, out.strip()) == (0, "turntable homed at 0.000 deg")


def test_move_outside_limits_is_one_line_and_exit_1(capsys):
    code, out, err = run(capsys, "turntable", "move", "190", "--sim")
    assert code == 1 and out == ""
    assert err == "rig turntable: error: turntable: 190 deg is outside the limits [-180, 180] deg\n"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["lights", "set", "30", "1", "--sim"], "channel 30 does not exist; channels are 0..28"),
        (["lights", "set", "3", "1.5", "--sim"], "level 1.5 of channel 3 is outside [0, 1]"),
        (["lights", "pattern", "nope", "--sim"], "unknown pattern 'nope'; valid: all, off"),
        (["status", "--config", "/nonexistent/rig.toml"], "no such configuration file"),
        (["status"], "the port in <default bench> is 'sim'; pass --sim or set a real port"),
    ],
)
def test_bad_input_gets_one_clear_line(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 1
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_lights_pattern_sim(capsys):
    code, out, _ = run(capsys, "lights", "pattern", "ring:1", "--sim", "--hold", "5")
    assert code == 0
    assert "light stage: 8 on (8, 9, 10, 11, 12, 13, 14, 15)" in out
    assert "every LED off again as rig exits" in out


def test_lights_hold_keeps_the_watchdog_fed(monkeypatch, capsys):
    import rig.bench

    seen = {}
    real_open = rig.bench.open_devices

    def spy(*a, **k):
        seen["devices"] = d = real_open(*a, **k)
        return d

    monkeypatch.setattr(rig.bench, "open_devices", spy)
    code, _, _ = run(capsys, "lights", "set", "3", "1", "--sim", "--hold", "10")
    d = seen["devices"]
    assert code == 0
    assert d.sim.clock.now() >= 10.0  # held 10 s (simulated) with a 2 s watchdog...
    assert d.sim.lightstage.watchdog_trips == 0  # ...without it ever tripping
    assert not d.sim.lightstage.any_on  # and off once the command ended


def test_unknown_port_is_one_line(capsys, tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        '[turntable]\nport = "/dev/does-not-exist"\n[lightstage]\nport = "loop://"\n'
        "channels = 1\npositions_m = [[0.0, 0.0, 1.0]]\n"
    )
    code, _, err = run(capsys, "status", "--config", str(cfg))
    assert code == 1
    assert err.startswith("rig status: error: turntable: cannot open port '/dev/does-not-exist'")
    assert err.count("\n") == 1


def test_wrong_device_on_the_port_is_refused(capsys, tmp_path):
    from sim.clock import RealClock
    from sim.lightstage import SimLightStage
    from sim.serial_sim import serve_pty

    stage = SimLightStage(RealClock(), boot_s=0.0)
    with serve_pty(stage) as server:  # a light stage where the turntable should be
        cfg = tmp_path / "rig.toml"
        cfg.write_text(
            f'[turntable]\nport = "{server.path}"\ntimeout_s = 0.3\n'
            f'[lightstage]\nport = "{server.path}"\nchannels = 1\n'
            "positions_m = [[0.0, 0.0, 1.0]]\n"
        )
        code, _, err = run(capsys, "turntable", "move", "10", "--config", str(cfg))
    assert code == 1
    assert "turntable: " in err and "answered as 'rig-lightstage'" in err
    assert "expected a 'rig-turntable'" in err


def test_sim_serve_then_real_serial_path(capsys, tmp_path):
    written = tmp_path / "pty.toml"
    result = {}
    th = threading.Thread(
        target=lambda: result.setdefault(
            "code", main(["sim", "serve", "--write-config", str(written), "--duration", "60"])
        )
    )
    th.start()
    try:
        for _ in range(200):
            if written.exists() and written.stat().st_size:
                break
            time.sleep(0.01)
        cfg = load_config(written)
        assert cfg.turntable.port.startswith("/dev/")
        assert main(["turntable", "home", "--config", str(written)]) == 0
        assert main(["turntable", "move", "-30", "--config", str(written)]) == 0
        assert main(["status", "--config", str(written)]) == 0
    finally:
        SERVE_STOP.set()
        th.join(10)
    out = capsys.readouterr().out
    assert "turntable at -30.000 deg" in out
    assert "turntable    idle, -30.000 deg, homed" in out
    assert result["code"] == 0


def test_grbl_dialect_status_and_move_sim(capsys, tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[turntable]\ndialect = "grbl"\n')
    code, out, err = run(capsys, "turntable", "move", "-60", "--sim", "--config", str(cfg))
    assert (code, out.strip()) == (0, "turntable at -60.000 deg"), err
    code, out, _ = run(capsys, "status", "--sim", "--config", str(cfg))
    assert code == 0 and "turntable    idle, 0.000 deg, homed" in out
    code, out, _ = run(capsys, "devices", "--sim", "--config", str(cfg))
    assert "grbl 1.1h.20190830 (serial TT0001, protocol grbl-1.1)" in out


def test_turntable_stop_from_a_second_terminal_while_a_grbl_move_runs(
    capsys, tmp_path, monkeypatch
):
    """Issue 16, point 3: the running process holds the port's lock; `rig turntable stop`
    writes the feed hold through an unlocked handle and the running move ends Stopped, at rest,
    still homed (over a real pty, real clock)."""
    from rig.devices.grbl import GrblTurntable
    from rig.devices.link import Stopped
    from sim.clock import RealClock
    from sim.serial_sim import serve_pty
    from sim.turntable import SimTurntable

    monkeypatch.setenv("RIG_STATE_DIR", str(tmp_path / "state"))  # the GRBL host record
    table = SimTurntable(
        RealClock(), dialect="grbl", boot_s=0.0, start_deg=0.5, grbl_settings={25: 36000.0}
    )
    with serve_pty(table) as server:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f'[turntable]\ndialect = "grbl"\nport = "{server.path}"\n')
        config = load_config(cfg).turntable
        g = GrblTurntable.from_url(server.path, config)
        g.connect()
        g.home()
        result = {}

        def move() -> None:
            try:
                g.move_to(170.0)
            except Stopped as exc:
                result["stopped"] = str(exc)

        th = threading.Thread(target=move)
        th.start()
        while not table.moving:
            time.sleep(0.002)
        code, out, err = run(capsys, "turntable", "stop", "--config", str(cfg))
        th.join(10)
        assert code == 0 and "stop sent to" in out, err
        assert "stopped at" in result["stopped"] and not table.moving and table.homed
        assert g.position() == pytest.approx(table.angle_deg, abs=g.tolerance_deg)
        assert table.angle_deg < 170.0
        g.close()
