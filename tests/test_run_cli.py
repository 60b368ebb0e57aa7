"""`rig run`: the steps it chains (argv of each), and what it does not redo on a rerun."""

from __future__ import annotations

import argparse
import os

import pytest

from rig.cli import main
from rig.pipeline.run import STEP_NAMES, run, steps


def _args(**kw) -> argparse.Namespace:
    base = dict(session="s1", sim=True, config=None, plan=None, sessions_dir="/data/sess",
                progress="none", redo=[], rig_main=main)  # fmt: skip
    return argparse.Namespace(**{**base, **kw})


def test_steps_chain_one_session_through_every_command():
    names = [(n, argv[0]) for n, argv in steps(_args())]
    assert names == [("capture", "capture"), ("process", "process"), ("calibrate", "calibrate"),
                     ("reconstruct", "reconstruct"), ("report", "report")]  # fmt: skip
    for _, argv in steps(_args()):
        i = argv.index("--session")
        assert argv[i + 1] == "s1" and argv[argv.index("--sessions-dir") + 1] == "/data/sess"
    capture = dict(steps(_args()))["capture"]
    assert "--sim" in capture and capture[capture.index("--progress") + 1] == "none"
    recon = dict(steps(_args()))["reconstruct"]
    assert recon[recon.index("--out") + 1] == "/data/sess/s1/reconstruct/brdf.npz"


def test_real_bench_passes_config_and_plan_and_no_sim():
    argv = dict(steps(_args(sim=False, config="rig.toml", plan="p.toml")))
    assert "--sim" not in argv["capture"]
    assert argv["capture"][-6:-2] == ["--config", "rig.toml", "--plan", "p.toml"]
    assert argv["calibrate"][-4:-2] == ["--config", "rig.toml"]


class FakeSteps:
    """rig.cli.main for `rig run`: each step writes its outputs from its inputs (deterministic,
    like the real steps), and the calls are recorded."""

    def __init__(self, root):
        self.root, self.calls = root, []

    def write(self, rel, data):
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.is_file() or path.read_bytes() != data:
            path.write_bytes(data)

    def __call__(self, argv):
        name = argv[0]
        self.calls.append(name)
        frames = b"".join(p.read_bytes() for p in sorted(self.root.glob("frames/*")))
        if name == "capture":
            for k in range(3):
                if not (self.root / f"frames/f{k}.dng").exists():
                    self.write(f"frames/f{k}.dng", f"frame {k}".encode())
        elif name == "process":  # like `rig process`: rewrites only what changes
            self.write("processed/index.json", b"index of " + frames)
        elif name == "calibrate":
            self.write("calibration/lights.json", b"lights from " + frames)
        elif name == "reconstruct":
            self.write("reconstruct/brdf.npz", b"fit of " + frames)
        elif name == "report":
            self.write("reconstruct/report.html", b"report")
            self.write("reconstruct/report.json", b"{}")
        return 0


@pytest.fixture
def rerun(tmp_path, capsys):
    """`rig run` on tmp_path/s1 with FakeSteps as the CLI it runs each step through: returns
    (steps run, stderr)."""
    fake = FakeSteps(tmp_path / "s1")

    def call(*redo, sessions_dir=str(tmp_path), progress="none"):
        fake.calls = []
        args = _args(sessions_dir=sessions_dir, progress=progress, redo=list(redo), rig_main=fake)
        assert run(args) == 0
        return fake.calls, capsys.readouterr().err

    return call


def test_rerun_skips_every_step_whose_inputs_have_the_same_content(tmp_path, rerun):
    def rerun_elsewhere(path):
        return rerun(sessions_dir=f"{path}/../{path.name}", progress="plain")

    calls, _ = rerun()
    assert calls == list(STEP_NAMES)
    calls, err = rerun()
    assert calls == []
    for k, name in enumerate(STEP_NAMES, 1):
        assert f"== rig run [{k}/5] {name}: up to date (--redo {name} to run it again)" in err
    # new mtimes and rewritten files with the same bytes are not new work
    for p in (tmp_path / "s1").rglob("*"):
        if p.is_file() and p.name != ".rig-run.json":
            data = p.read_bytes()
            p.unlink()
            p.write_bytes(data)
            os.utime(p, (1e9, 1e9))
    assert rerun()[0] == []
    # the same session named through another path, shown with other progress: still up to date
    assert rerun_elsewhere(tmp_path)[0] == []


def test_redo_forces_one_step_and_changed_content_reruns_what_depends_on_it(tmp_path, rerun):
    rerun()
    assert rerun("calibrate")[0] == ["calibrate"]
    # a frame with new content: everything downstream of it, and nothing before it
    (tmp_path / "s1" / "frames" / "f1.dng").write_bytes(b"another frame")
    assert rerun()[0] == ["capture", "process", "calibrate", "reconstruct", "report"]
    # a damaged output (the fit) is rebuilt; the rebuilt fit has the bytes the report was made
    # from, so the report is still up to date
    (tmp_path / "s1" / "reconstruct" / "brdf.npz").write_bytes(b"damaged")
    assert rerun()[0] == ["reconstruct"]
    assert rerun("all")[0] == list(STEP_NAMES)
    # --redo process passes --force
    argv = dict(steps(_args(redo=["process"])))["process"]
    assert "--force" in argv and "--force" not in dict(steps(_args()))["process"]


def test_progress_option_reaches_every_step():
    for _, argv in steps(_args(progress="plain")):
        assert argv[argv.index("--progress") + 1] == "plain"
