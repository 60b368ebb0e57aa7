"""No option is silently ignored: every option of every `rig` subcommand is read by the code that
runs it (issue 23: `rig capture --camera video:0` wrote a simulated session, exit 0).

Static and cheap: for each leaf subcommand, the source of the module holding its ``func`` and of
the rig.commands / rig.pipeline / rig.exporters / rig.report modules it imports (transitively) must read each dest:
``args.DEST``, ``getattr(args, "DEST"...)``, or the literal ``"DEST"`` in a module that reads
options by name (``getattr(args, name``). A new option nobody reads fails here.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

from rig.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
GLOBAL = {"help", "version", "verbose", "command", "func"}
_IMPORT = re.compile(r"^\s*(?:from\s+(rig\.(?:commands|pipeline|exporters|report)[\w.]*)\s+import\s+([\w, ()]+)|"
                     r"import\s+(rig\.(?:commands|pipeline|exporters|report)[\w.]*))", re.M)  # fmt: skip


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, sub in subs[0].choices.items():
        yield from _leaves(sub, (*path, name))


def _module_source(name: str) -> str:
    mod = sys.modules.get(name) or importlib.import_module(name)
    return Path(mod.__file__).read_text("utf-8")


def _sources(module: str) -> str:
    """The module's source and that of the rig.commands / rig.pipeline modules it imports."""
    seen, todo, text = set(), [module], []
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            src = _module_source(name)
        except (ImportError, TypeError):
            continue
        text.append(src)
        for m in _IMPORT.finditer(src):
            base = m.group(1) or m.group(3)
            todo.append(base)
            if m.group(2):  # from rig.pipeline import capture, run: submodules too
                todo += [f"{base}.{n.strip()}" for n in m.group(2).strip("()").split(",")]
    return "\n".join(text)


def _unread() -> dict[str, list[str]]:
    out = {}
    for path, parser in _leaves(build_parser()):
        func = parser.get_default("func")
        if func is None:
            continue
        src = _sources(func.__module__)
        by_name = re.search(r"getattr\(\s*args\s*,\s*\w+\s*[,)]", src) is not None
        missing = []
        for action in parser._actions:
            dest = action.dest
            if (
                dest in GLOBAL
                or dest == argparse.SUPPRESS
                or (not action.option_strings and (dest.endswith("_command")))
            ):
                continue
            read = (
                re.search(rf"\bargs\.{dest}\b", src)
                or re.search(rf"getattr\(\s*args\s*,\s*[\"']{dest}[\"']", src)
                or (by_name and re.search(rf"[\"']{dest}[\"']", src))
            )
            if not read:
                missing.append(action.option_strings[0] if action.option_strings else dest)
        if missing:
            out[" ".join(path)] = missing
    return out


def test_every_option_of_every_command_is_read():
    assert _unread() == {}


def test_the_check_catches_an_option_nobody_reads(monkeypatch):
    """Inject an option into `rig process` that no code reads: the check names it."""
    original = build_parser

    def with_extra():
        parser = original()
        for path, leaf in _leaves(parser):
            if path == ("process",):
                leaf.add_argument("--frobnicate", help="read by nobody")
        return parser

    monkeypatch.setattr(sys.modules[__name__], "build_parser", with_extra)
    assert _unread().get("process") == ["--frobnicate"]
