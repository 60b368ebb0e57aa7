"""Issue 26 through the CLI: what `rig status` and `rig turntable stop` say with a GRBL table."""

from __future__ import annotations

import _thread
import threading
import time

from rig.bench import config_text, with_ports
from rig.cli import main
from rig.config import load_config
from rig.devices.grbl import GrblTurntable
from rig.errors import DeviceAlarm
from sim.clock import RealClock
from sim.lightstage import SimLightStage
from sim.serial_sim import serve_pty
from sim.turntable import SimTurntable


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_status_says_why_it_trusts_the_home(capsys, tmp_path):
    """Case 6: `rig status` gives the reason next to "homed"."""
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[turntable]\ndialect = "grbl"\n')
    code, out, err = run(capsys, "status", "--sim", "--config", str(cfg))
    assert code == 0, err
    assert "turntable    idle, 0.000 deg, homed\n" in out
    assert "(homed: $H completed for this host; token written as G92 Y/Z" in out


def test_turntable_stop_from_a_second_terminal_during_homing_sends_a_reset(
    capsys, tmp_path, monkeypatch
):
    """Case 5 over a real pty: the homing process holds the port; `rig turntable stop` finds
    the homing in this host's record, writes 0x18 (GRBL ignores `!` while homing) and says so;
    the homing process reports ALARM:6 and not homed."""
    monkeypatch.setenv("RIG_STATE_DIR", str(tmp_path / "state"))
    table = SimTurntable(RealClock(), dialect="grbl", boot_s=0.0, grbl_settings={25: 600.0})
    with serve_pty(table) as server:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f'[turntable]\ndialect = "grbl"\nport = "{server.path}"\n')
        g = GrblTurntable.from_url(server.path, load_config(cfg).turntable)
        g.connect()
        result = {}

        def home() -> None:
            try:
                g.home()
            except DeviceAlarm as exc:
                result["home"] = str(exc)

        th = threading.Thread(target=home)
        th.start()
        while table.grbl.state != "Home":
            time.sleep(0.002)
        code, out, err = run(capsys, "turntable", "stop", "--config", str(cfg))
        th.join(10)
        assert code == 0, err
        assert "GRBL ignores a feed hold while homing: sent a soft reset (0x18)" in out
        assert "homing aborted" in result["home"] and "ALARM:6" in result["home"]
        assert (table.grbl.state, table.grbl.alarm) == ("Alarm", 6) and not table.homed
        g.close()


def test_ctrl_c_during_rig_turntable_home_resets_grbl_and_says_so(capsys, tmp_path, monkeypatch):
    """Case 5 over a real pty: Ctrl-C (KeyboardInterrupt in the main thread) during homing:
    rig sends 0x18, says what happened, exits 130; GRBL is in ALARM:6, the table not homed."""
    monkeypatch.setenv("RIG_STATE_DIR", str(tmp_path / "state"))
    clock = RealClock()
    table = SimTurntable(clock, dialect="grbl", boot_s=0.0, grbl_settings={25: 600.0})
    with serve_pty(table) as server, serve_pty(SimLightStage(clock, boot_s=0.0)) as stage:
        cfg = tmp_path / "rig.toml"
        bench = with_ports(config_text(None), server.path, stage.path)
        cfg.write_text(bench.replace('dialect = "rig"', 'dialect = "grbl"', 1))

        def ctrl_c() -> None:
            deadline = time.monotonic() + 20
            while table.grbl.state != "Home" and time.monotonic() < deadline:
                time.sleep(0.002)
            time.sleep(0.3)
            _thread.interrupt_main()

        th = threading.Thread(target=ctrl_c)
        th.start()
        code, _, err = run(capsys, "turntable", "home", "--config", str(cfg))
        th.join(10)
    assert code == 130, err
    assert "homing aborted (Ctrl-C): rig sent a soft reset (0x18)" in err
    assert (table.grbl.state, table.grbl.alarm) == ("Alarm", 6) and not table.homed
