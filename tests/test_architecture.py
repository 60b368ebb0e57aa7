"""The house's layers, read from the code: every import of a project module at any depth (module
level and inside functions) is an arrow. No arrow runs from a lower layer to a higher one, no
circle of modules imports itself, and only `rig/cli.py` imports `rig.commands`.

The layers, lowest first (docs/architecture.md): the shared errors and progress bars, then
reconstruct -> calibrate -> capture -> the rig core (configuration, devices, bench) beside sim ->
the rig pipeline -> report / exporters -> commands -> cli; bench/ (benchmarks) on top.
"""

from __future__ import annotations

import ast
import importlib
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("reconstruct", "calibrate", "capture", "rig", "sim", "bench")

#: (layer, module prefixes), lowest first; the longest prefix that matches places a module
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("rig.errors", "rig.lazy", "rig.progress", "rig.devices.roles", "rig")),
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
    from sim import imageset
    from sim.video import ENCODINGS

    assert defaults.FIT_MODES == MODES
    assert defaults.DEFAULT_BATCH_FRAMES == DEFAULT_BATCH_FRAMES
    assert defaults.VIDEO_ENCODINGS == tuple(ENCODINGS)
    assert defaults.IMAGESET_SHAPES == imageset.SHAPES
    assert defaults.IMAGESET_ENCODINGS == tuple(imageset.ENCODINGS)
    assert defaults.IMAGESET_INTENSITY_FILES == imageset.INTENSITY_FILES


def test_the_choices_that_help_shows_are_the_numeric_modules_own():
    """The choice lists and defaults a parser takes from `rig.pipeline.defaults` (so that it
    imports no numpy) are those of the modules that use them: same names, same order."""
    from capture import colour, hdr, image_sets, raw
    from reconstruct import bases, colourspace
    from rig.pipeline import calibration, defaults, run

    assert defaults.BASIS_NAMES == tuple(bases.basis_names())
    assert defaults.DEFAULT_BASIS == bases.DEFAULT_BASIS
    assert defaults.RGB_SPACES == colourspace.SPACES
    assert defaults.RGB_SPACE_ALIASES == tuple(colourspace.ALIASES)
    assert defaults.PROCESS_SPACES == colour.SPACES
    assert defaults.HDR_WEIGHTINGS == tuple(hdr.WEIGHTINGS)
    assert defaults.DEMOSAIC_METHODS == tuple(raw.DEMOSAIC)
    assert defaults.IMAGE_SET_LAYOUTS == image_sets.LAYOUTS
    assert defaults.LIGHT_FRAMES == image_sets.LIGHT_FRAMES
    assert defaults.CALIBRATION_STEPS == calibration.STEPS
    assert defaults.RUN_STEPS == run.STEP_NAMES


#: what no ``rig CMD --help`` may import: the numeric stack and what sits on it
HEAVY = ("numpy", "scipy", "numba", "cv2", "matplotlib", "dask", "colour", "OpenEXR")
_HELP_PROBE = """
import contextlib, io, json, sys
from rig.cli import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    try:
        main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "help": out.getvalue()[:40],
                  "heavy": sorted(m for m in sys.modules if m.split(".")[0] in %r)}))
"""


def test_help_of_every_command_imports_no_numeric_module():
    """``rig --help`` and ``rig CMD --help`` of every command (and a few nested actions), each in
    a fresh interpreter, print their help and import none of `HEAVY`: a parser needs plain
    values only (`rig.pipeline.defaults`)."""
    import json
    import os
    import subprocess
    import sys

    from rig.commands import COMMANDS

    argvs = [[], *([c] for c in COMMANDS), ["session", "import"], ["sim", "video"],
             ["brdf", "export"], ["turntable", "move"]]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    found = {}
    for argv in argvs:
        done = subprocess.run([sys.executable, "-c", _HELP_PROBE % (HEAVY,), *argv, "--help"],
                              cwd=ROOT, env=env, capture_output=True, text=True, check=True)  # fmt: skip
        probe = json.loads(done.stdout.strip().splitlines()[-1])
        assert probe["code"] == 0 and probe["help"].startswith("usage: rig"), (argv, probe)
        found[" ".join(["rig", *argv])] = probe["heavy"]
    assert found == {k: [] for k in found}, {k: v for k, v in found.items() if v}


_EXIT_PROBE = """
import atexit, gc, sys
from rig.cli import main
atexit.register(lambda: print("frozen", gc.get_freeze_count()))  # runs after main's handlers
sys.argv, argv = ["rig", "plan", "--help"], %r
try:
    main(list(argv)) if argv else main()  # a call with its arguments, or the program
except SystemExit:
    pass
"""


def test_rig_as_a_program_freezes_the_heap_at_exit_and_a_call_does_not():
    """`rig.cli.main()` run as the program (argv from sys.argv) has the interpreter's exit skip
    the garbage collector's walks (`gc.freeze` at exit: issue 21, docs/benchmarks.md); a call
    with an argument list, as the tests and the benches make, leaves the collector alone."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    counts = []
    for argv in ((), ("plan", "--help")):
        done = subprocess.run([sys.executable, "-c", _EXIT_PROBE % (argv,)], cwd=ROOT, env=env,
                              capture_output=True, text=True, check=True)  # fmt: skip
        counts.append(int(done.stdout.split("frozen")[-1]))
    assert counts[0] > 10_000 and counts[1] == 0, counts


@pytest.mark.parametrize(
    "package", ["reconstruct", "reconstruct.multiframe", "calibrate", "capture", "sim"]
)
def test_every_public_name_of_a_lazy_package_face_resolves(package):
    """A name in a package's ``__all__`` that its face cannot import fails at first use, far
    from the cause (``from reconstruct import *``): each must resolve, from the module named."""
    face = importlib.import_module(package)
    assert sorted(face.__all__) == sorted(face._EXPORTS)
    for name in face.__all__:
        assert getattr(face, name) is getattr(importlib.import_module(face._EXPORTS[name]), name)
