"""The house's layers, read from the code: every import of a project module at any depth (module
level and inside functions) is an arrow. No arrow runs from a lower layer to a higher one, no
circle of modules imports itself, and only `rig/cli.py` imports `rig.commands`.

The layers, lowest first (docs/architecture.md): the shared errors and progress bars, then
reconstruct -> calibrate -> capture -> the rig core (configuration, devices, bench) beside sim ->
the rig pipeline -> report / exporters -> commands -> cli; bench/ (benchmarks) on top.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("reconstruct", "calibrate", "capture", "rig", "sim", "bench")

#: (layer, module prefixes), lowest first; the longest prefix that matches places a module
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("rig.errors", "rig.progress", "rig.devices.roles", "rig")),
    ("reconstruct", ("reconstruct",)),
    ("calibrate", ("calibrate",)),
    ("capture", ("capture",)),
    ("rig core", ("rig.config", "rig.devices", "rig.bench", "rig.mitsuba_plugin", "sim")),
    ("rig pipeline", ("rig.pipeline",)),
    ("report / exporters", ("rig.report", "rig.exporters")),
    ("commands", ("rig.commands",)),
    ("cli", ("rig.cli", "rig.__main__")),
    ("benchmarks", ("bench",)),
]
RANK = {prefix: rank for rank, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    """Every project module (dotted name -> file); tests are no module of the house."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[module_name(path)] = path
    return found


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function?) for every import in the file. ``from
    P import N`` is an arrow to P.N when that is a module, else to P (the module defining N)."""
    tree = ast.parse(path.read_text("utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            targets = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                           for a in child.names]  # fmt: skip
            for target in targets:
                while target and target not in modules:  # `import a.b.c` of a non-module tail
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.append((target, child.lineno, in_function))
            visit(child, nested)

    visit(tree, False)
    return found


@cache
def import_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], int]]:
    """Arrows between project modules and the first line of each."""
    modules = project_modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    lines: dict[tuple[str, str], int] = {}
    for name, path in modules.items():
        for target, line, _ in imports_of(name, path, modules):
            graph[name].add(target)
            lines.setdefault((name, target), line)
    return graph, lines


def layer_of(module: str) -> int:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        rank = RANK.get(".".join(parts[:k]))
        if rank is not None:
            return rank
    raise AssertionError(f"{module}: in no layer of LAYERS; add it there")


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def _edges_inside(comp: list[str], graph, lines) -> str:
    members = set(comp)
    return "; ".join(f"{a} -> {b} (line {lines[a, b]})" for a in comp
                     for b in sorted(graph[a] & members))  # fmt: skip


def test_no_import_circles():
    graph, lines = import_graph()
    found = cycles(graph)
    assert not found, "import circles:\n" + "\n".join(
        f"  {len(c)} modules: {_edges_inside(c, graph, lines)}" for c in found
    )


def test_no_arrow_runs_up_a_layer():
    graph, lines = import_graph()
    up = [f"  {a} ({LAYERS[layer_of(a)][0]}) -> {b} ({LAYERS[layer_of(b)][0]}), line {lines[a, b]}"
          for a in sorted(graph) for b in sorted(graph[a]) if layer_of(b) > layer_of(a)]  # fmt: skip
    assert not up, "imports from a lower layer to a higher one:\n" + "\n".join(up)


def test_only_the_cli_imports_the_commands():
    graph, lines = import_graph()
    bad = [f"  {a} -> {b}, line {lines[a, b]}" for a in sorted(graph) for b in sorted(graph[a])
           if b.split(".")[:2] == ["rig", "commands"] and a.split(".")[:2] != ["rig", "commands"]
           and a != "rig.cli"]  # fmt: skip
    assert not bad, "rig.commands imported outside rig/cli.py:\n" + "\n".join(bad)


def test_the_checks_see_a_circle_and_an_upward_arrow():
    """The checks themselves: a made-up graph with a circle and an arrow up is caught."""
    graph = {"reconstruct.a": {"rig.pipeline.b"}, "rig.pipeline.b": {"reconstruct.a"},
             "capture.c": set()}  # fmt: skip
    assert cycles(graph) == [["reconstruct.a", "rig.pipeline.b"]]
    assert layer_of("reconstruct.a") < layer_of("rig.pipeline.b") < layer_of("rig.commands.x")
    assert layer_of("rig.errors") < layer_of("reconstruct.fit")


def test_the_command_table_names_every_command_as_its_module_does():
    """`rig.commands.COMMANDS` (what ``rig --help`` lists without importing the modules) is what
    the modules register: the same commands, modules and one-line help, in the same order."""
    import argparse
    import importlib

    from rig.commands import COMMANDS, MODULES

    registered = {}
    for module in MODULES:
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(f"rig.commands.{module}").register(sub)
        registered.update({a.dest: (module, a.help) for a in sub._choices_actions})
    assert registered == COMMANDS
    assert list(registered) == list(COMMANDS)


def test_the_defaults_that_help_shows_are_the_fits_own():
    """`rig.pipeline.defaults` names a few of `reconstruct.multiframe`'s values so that a parser is
    built without numba (and `sim.video`'s encodings): they are the same values."""
    from reconstruct.multiframe import DEFAULT_BATCH_FRAMES, MODES
    from rig.pipeline import defaults
    from sim.video import ENCODINGS

    assert defaults.FIT_MODES == MODES
    assert defaults.DEFAULT_BATCH_FRAMES == DEFAULT_BATCH_FRAMES
    assert defaults.VIDEO_ENCODINGS == tuple(ENCODINGS)
