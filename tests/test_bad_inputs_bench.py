"""bench/bad_inputs.py, cheaply: its case list, and its verdicts on the 4-frame session of
test_robustness (commands run in process instead of a fresh interpreter each)."""

import contextlib
import importlib.util
import io
import subprocess
import sys
from pathlib import Path

import pytest
from test_robustness import s1  # noqa: F401  (the fixture)

from rig.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bad_inputs", ROOT / "bench" / "bad_inputs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["bad_inputs"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _in_process(argv, cwd, mount="", sessions=None, background=False):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def test_the_table_covers_the_issue_and_more(bench):
    cases = bench.cases()
    assert len(cases) >= 58 and [c.id for c in cases] == list(range(1, len(cases) + 1))
    groups = {c.group for c in cases}
    assert groups == {"store", "names", "paths", "inputs", "config", "locks"}
    assert all(c.expect in ("error", "ok") for c in cases)


def test_verdicts_on_a_small_session(bench, s1, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.setattr(bench, "run", _in_process)
    work, cache = tmp_path / "work", {}
    lost_journal = next(c for c in bench.cases() if c.what == "journal.jsonl deleted; rig process")
    r = bench.run_case(lost_journal, work, s1, tmp_path, cache)
    assert (r.verdict, r.code) == ("ok", 1) and "rig session repair" in r.message
    # an intact session verifies: a case that expects an error there is called SILENT
    silent = bench.Case("store", "t", bench._session(lambda ws: [ws.on("session", "verify")]),
                        "error", "x", id=99)  # fmt: skip
    assert bench.run_case(silent, work, s1, tmp_path, cache).verdict == "SILENT"
    # an error that does not say what the case looks for is UNCLEAR
    unclear = bench.Case("store", "t", bench._session(lambda ws: [["process", "--session", "no",
                         *ws.d()]]), "error", "journal", id=98)  # fmt: skip
    assert bench.run_case(unclear, work, s1, tmp_path, cache).verdict == "UNCLEAR"

    # a command that deletes a frame is LOST
    def deleting(argv, cwd, *rest, **kw):
        for p in (work / "cases" / "97" / "S" / "s1" / "frames").glob("*.dng"):
            p.unlink()
            break
        return _in_process(argv, cwd)

    monkeypatch.setattr(bench, "run", deleting)
    lost = bench.Case("store", "t", bench._session(lambda ws: [ws.on("session", "show")]), "ok",
                      "session", id=97)  # fmt: skip
    assert bench.run_case(lost, work, s1, tmp_path, cache).verdict == "LOST"
