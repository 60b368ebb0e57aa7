"""Every command's bench and plan (issue 25): --config / --plan, else ./rig.toml and ./plan.toml
when present (saying so), else the built-in simulated bench; install advice that names the
checkout's extra, not the unrelated 'rig' on PyPI."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.config import extra_hint, find_bench_files
from rig.errors import ConfigError


def test_files_of_the_current_folder_are_used_and_said(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    empty = find_bench_files()
    assert (empty.config, empty.plan, empty.sim, empty.notes) == (None, None, True, ())
    (tmp_path / "rig.toml").write_text("")
    (tmp_path / "plan.toml").write_text("")
    found = find_bench_files()
    assert (found.config, found.plan, found.sim) == (Path("rig.toml"), Path("plan.toml"), False)
    assert [n.split(" found")[0] for n in found.notes] == ["using ./rig.toml", "using ./plan.toml"]
    simulated = find_bench_files(sim=True)
    assert simulated.config == Path("rig.toml") and simulated.sim
    assert "(simulated: --sim)" in simulated.notes[0]
    # given files win, silently; a command without a plan does not mention it
    given = find_bench_files("other.toml", "p2.toml")
    assert (given.config, given.plan, given.notes) == (Path("other.toml"), Path("p2.toml"), ())
    assert len(find_bench_files(plan_used=False).notes) == 1  # the bench only
    elsewhere = find_bench_files(cwd=tmp_path / "..")
    assert elsewhere.config is None


def test_install_advice_names_the_checkout_extra():
    hint = extra_hint("camera", "gphoto2")
    assert "pip install -e '.[camera]'" in hint and "pip install gphoto2" in hint
    assert "another project" in hint


def test_gphoto2_camera_without_the_package_says_how_to_install(monkeypatch):
    import builtins

    from rig.devices.cameras.gphoto import GPhoto2Camera

    real = builtins.__import__

    def no_gphoto(name, *args, **kw):
        if name == "gphoto2":
            raise ImportError("No module named 'gphoto2'")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_gphoto)
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[camera\]'"):
        GPhoto2Camera.open()


def test_one_raw_frame_size_for_every_disk_estimate():
    from rig.config import ASSUMED_RAW_BYTES, load_config, parse_config, raw_frame_bytes

    default = load_config(None)
    assert raw_frame_bytes(default, 1_000_000) == (1_000_000, "the simulated camera's DNG")
    size, why = raw_frame_bytes(default)
    assert size == ASSUMED_RAW_BYTES and "set [camera] frame_bytes" in why
    given = parse_config({"camera": {"frame_bytes": 25_000_000}}, "rig.toml")
    assert raw_frame_bytes(given) == (25_000_000, "[camera] frame_bytes of rig.toml")
    assert raw_frame_bytes(given, 1_000_000)[0] == 1_000_000  # simulated: what the sim writes
    with pytest.raises(ConfigError, match=r"camera\.frame_bytes = 0 must be a positive integer"):
        raw_frame_bytes(parse_config({"camera": {"frame_bytes": 0}}, "rig.toml"))


def test_a_parsed_command_line_gets_the_files_once(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from rig.config import use_bench_files

    monkeypatch.chdir(tmp_path)
    (tmp_path / "rig.toml").write_text("")
    (tmp_path / "plan.toml").write_text("")
    said: list[str] = []
    args = SimpleNamespace(config=None, plan=None, sim=False)
    use_bench_files(args, said.append)
    assert (args.config, args.plan) == ("rig.toml", "plan.toml") and len(said) == 2
    use_bench_files(args, said.append)
    assert len(said) == 2  # once per command line
    given = SimpleNamespace(config=Path("b.toml"), sim=True)  # a command without a plan
    use_bench_files(given, said.append)
    assert given.config == Path("b.toml") and not hasattr(given, "plan") and len(said) == 2


# ------------------------------------------------------------------ the commands in a bench folder
def _bench_folder(tmp_path, monkeypatch):
    from rig.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RIG_SESSIONS_DIR", raising=False)
    assert main(["init"]) == 0
    return main


def test_rig_init_writes_a_real_bench_with_a_frame_size(tmp_path, monkeypatch):
    import tomllib

    _bench_folder(tmp_path, monkeypatch)
    bench = (tmp_path / "rig.toml").read_text()
    plan = (tmp_path / "plan.toml").read_text()
    assert tomllib.loads(bench)["camera"]["frame_bytes"] > 0
    assert "pip install -e '.[camera]'" in bench and "raw; pip install 'rig[camera]')" not in bench
    assert "simulated light stage" not in plan and tomllib.loads(plan)["settle_s"] > 0


def test_commands_in_a_bench_folder_use_its_rig_toml_and_say_so(tmp_path, monkeypatch, capsys):
    main = _bench_folder(tmp_path, monkeypatch)
    capsys.readouterr()
    # the bench of rig init points at /dev/ttyUSB0: a command that read it tries that port
    assert main(["status"]) == 1
    err = capsys.readouterr().err
    assert "using ./rig.toml found in this folder" in err and "/dev/ttyUSB0" in err
    assert main(["turntable", "move", "30"]) == 1
    assert "/dev/ttyUSB0" in capsys.readouterr().err
    # --sim simulates the bench the file describes
    assert main(["status", "--sim"]) == 0
    assert "(simulated: --sim)" in capsys.readouterr().err


def test_dry_run_and_doctor_give_one_disk_estimate(tmp_path, monkeypatch, capsys):
    import re

    import rig.pipeline.capture
    import rig.pipeline.plancheck

    def no_prediction(plan, config):  # the plan check's prediction is tested in test_plancheck
        raise ConfigError("prediction left out by this test")

    monkeypatch.setattr(rig.pipeline.capture, "quick_check", no_prediction)
    monkeypatch.setattr(rig.pipeline.plancheck, "quick_check", no_prediction)
    main = _bench_folder(tmp_path, monkeypatch)
    capsys.readouterr()
    assert main(["capture", "--session", "d", "--dry-run"]) in (0, 1)
    out = capsys.readouterr()
    assert "using ./plan.toml found in this folder" in out.err
    dry = float(re.search(r"disk: ([0-9.]+) MB for the session", out.out).group(1))
    main(["doctor"])
    doc = capsys.readouterr().out
    need = float(re.search(r"needs about ([0-9.]+) GB", doc).group(1))
    assert dry > 0 and abs(dry / 1e3 - need) <= 0.01, (dry, need)


def test_a_transient_progress_bar_is_one_line_in_a_log(capsys):
    from rig.progress import progress_bar

    for _ in progress_bar(range(16), mode="plain", desc="detect board", unit="view", leave=False):
        pass
    bar = progress_bar(mode="plain", total=40, desc="LED frames", unit="frame", leave=False)
    for _ in range(40):
        bar.update(1)
    bar.close()
    bar.close()
    assert capsys.readouterr().err.splitlines() == ["detect board: 16/16 view",
                                                    "LED frames: 40/40 frame"]  # fmt: skip


def test_rerun_hints_keep_the_sessions_folder_and_bench_and_quote_paths():
    import shlex
    from argparse import Namespace

    from rig.pipeline.capture import _resume_flags
    from rig.pipeline.run import rerun_command

    args = Namespace(session="s1", sessions_dir="my sessions", config=None, plan="p 2.toml",
                     sim=True, camera=None, scene=None)  # fmt: skip
    hint = rerun_command(args)
    assert shlex.split(hint) == ["rig", "run", "--session", "s1", "--sessions-dir", "my sessions",
                                 "--plan", "p 2.toml", "--sim"]  # fmt: skip
    assert _resume_flags(args) == ["--plan", "p 2.toml", "--sessions-dir", "my sessions", "--sim"]


def test_brdf_export_refuses_the_suffix_before_projecting(tmp_path, monkeypatch, capsys):
    import rig.exporters.export as export
    from rig.cli import main

    def projection(*a, **k):  # the slow step: never reached for a wrong suffix
        raise AssertionError("projected before the suffix was checked")

    monkeypatch.setattr(export, "project_principled", projection)
    monkeypatch.setattr(export, "load_any_brdf", projection)
    code = main(["brdf", "export", str(tmp_path / "m.npz"), "--format", "mtlx",
                 "--out", str(tmp_path / "m.txt")])  # fmt: skip
    assert code == 1
    assert "has suffix '.txt'; format mtlx writes .mtlx" in capsys.readouterr().err
