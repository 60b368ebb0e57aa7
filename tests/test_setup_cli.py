"""`rig init` and `rig doctor`: what init writes parses and round-trips through doctor; doctor
names every failing part of a bench and exits 1, and passes a bench that answers."""

from __future__ import annotations

import tomllib

from capture.plan import load_plan
from rig.bench import with_ports
from rig.cli import main
from rig.config import load_config


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_init_writes_a_bench_and_plan_that_parse(tmp_path, capsys):
    code, out, _ = run(capsys, "init", "--dir", str(tmp_path))
    assert code == 0 and "wrote" in out
    cfg = load_config(tmp_path / "rig.toml")
    assert cfg.turntable.port == "/dev/ttyUSB0" and cfg.lightstage.port == "/dev/ttyUSB1"
    assert cfg.camera["driver"] == "gphoto2"
    # the real bench keeps the default bench's geometry, so the simulated figures carry over
    default = load_config(None)
    assert cfg.lightstage.channels == default.lightstage.channels
    assert (cfg.lightstage.led_positions == default.lightstage.led_positions).all()
    mine, builtin = load_plan(tmp_path / "plan.toml"), load_plan(None)
    assert (mine.name, mine.blocks) == (builtin.name, builtin.blocks)
    # the commented file is still plain TOML to any reader
    assert tomllib.loads((tmp_path / "rig.toml").read_text())["turntable"]["dialect"] == "rig"


def test_init_never_overwrites_without_force(tmp_path, capsys):
    (tmp_path / "rig.toml").write_text("# mine\n")
    code, out, err = run(capsys, "init", "--dir", str(tmp_path))
    assert code == 1 and out == ""
    assert "already exist" in err and "--force" in err
    assert (tmp_path / "rig.toml").read_text() == "# mine\n"
    assert not (tmp_path / "plan.toml").exists()
    assert run(capsys, "init", "--dir", str(tmp_path), "--force")[0] == 0
    assert load_config(tmp_path / "rig.toml").turntable.port == "/dev/ttyUSB0"


def test_doctor_sim_bench_is_all_ok(tmp_path, capsys):
    code, out, _ = run(capsys, "doctor", "--sim", "--sessions-dir", str(tmp_path / "s"))
    assert code == 0, out  # a predicted miss would be a warning, not a failure
    # the default plan's LEDs behind the object reach theta_d 80 deg (issue 22): no theta_d gap
    # and no predicted miss (before it, "6 of 7 checks ok; warnings: prediction")
    assert "7 of 7 checks ok" in out and "[warn]" not in out
    line = next(ln for ln in out.splitlines() if "prediction" in ln)
    assert "worst predicted novel-lighting error" in line and "theta_d gap" not in line
    assert "rig-turntable sim-1.0" in out and "rig-lightstage sim-1.0" in out


def test_doctor_names_each_failure(tmp_path, capsys):
    code, out, _ = run(capsys, "init", "--dir", str(tmp_path))
    missing = tmp_path / "no-such-tty"
    text = with_ports((tmp_path / "rig.toml").read_text(), str(missing), str(missing) + "1")
    (tmp_path / "rig.toml").write_text(text.replace('driver = "gphoto2"', 'driver = "nope"'))
    code, out, _ = run(capsys, "doctor", "--config", str(tmp_path / "rig.toml"))
    assert code == 1
    lines = {ln[7:19].strip(): ln for ln in out.splitlines() if ln.startswith("[")}
    assert lines["config"].startswith("[ok  ]") and lines["plan"].startswith("[ok  ]")
    assert lines["turntable"].startswith("[FAIL]") and str(missing) in lines["turntable"]
    assert lines["light stage"].startswith("[FAIL]")
    assert lines["camera"].startswith("[FAIL]") and "'nope' is unknown" in lines["camera"]
    assert "failing: turntable, light stage, camera" in out


def test_doctor_bad_config_is_one_failure(tmp_path, capsys):
    (tmp_path / "rig.toml").write_text("[turntable]\ndialect = 'smoke-signals'\n")
    code, out, _ = run(capsys, "doctor", "--config", str(tmp_path / "rig.toml"))
    assert code == 1
    assert out.count("[FAIL]") == 1 and "smoke-signals" in out


def test_doctor_real_serial_path_on_ptys(tmp_path, capsys):
    """The simulated firmware on pseudo-terminals stands in for the boards: doctor opens the
    ports through pyserial, handshakes, and reports each identity."""
    from sim.clock import RealClock
    from sim.lightstage import SimLightStage
    from sim.serial_sim import PtyServer
    from sim.turntable import SimTurntable

    cfg = load_config(None)
    clock = RealClock()
    table = SimTurntable(clock, dialect="rig", min_deg=-180, max_deg=180)
    stage = SimLightStage(clock, channels=cfg.lightstage.channels, watchdog_s=2.0)
    incoming = tmp_path / "incoming"
    incoming.mkdir()
    with PtyServer(table) as pt, PtyServer(stage) as pl:
        run(capsys, "init", "--dir", str(tmp_path))
        text = with_ports((tmp_path / "rig.toml").read_text(), pt.path, pl.path)
        text = text.replace('driver = "gphoto2"', f'driver = "hotfolder:{incoming}"')
        (tmp_path / "rig.toml").write_text(text)
        code, out, _ = run(
            capsys, "doctor", "--config", str(tmp_path / "rig.toml"),
            "--sessions-dir", str(tmp_path / "sessions"),
        )  # fmt: skip
    assert code == 0, out
    assert f"{pt.path}: rig-turntable" in out and f"{pl.path}: rig-lightstage" in out
    # rig init writes [camera] frame_bytes: the estimate uses it and says so
    assert "hotfolder" in out and "30.00 MB a raw frame: [camera] frame_bytes of" in out
