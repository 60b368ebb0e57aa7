"""Subcommand modules of the `rig` CLI, in the order `rig --help` lists them.

Each module has ``register(subparsers)``, which adds its parser(s) and sets ``func(args) ->
int``. `COMMANDS` names each command's module and its one-line help, so that `rig.cli` builds
the parser of the command asked for alone (and ``rig --help`` imports no command module); a new
command is a line here and a ``register`` in its module (tests/test_architecture.py checks that
the two agree).
"""

from __future__ import annotations

from rig.pipeline.sessions import sessions_dir

#: command -> (module in rig.commands that registers it, its one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "devices": ("devices", "serial ports found and which device answers on each"),
    "status": ("devices", "state of the turntable and light stage"),
    "turntable": ("devices", "home, move or stop the turntable"),
    "lights": ("devices", "set LED channels, light a pattern, or all off"),
    "sim": ("devices", "the simulated bench"),
    "capture": ("capture", "run a capture plan into a session (resumes an interrupted one)"),
    "process": ("capture", "HDR images of every exposure group of a session"),
    "session": ("capture", "list, show, verify, import or export sessions"),
    "plan": ("plan", "check a capture plan before capturing"),
    "reconstruct": ("reconstruct", "fit a sparse BRDF to an image with known normals and lighting"),
    "render": ("reconstruct", "render a BRDF on a normal map under an environment"),
    "brdf": ("reconstruct", "BRDF files: export, plot"),
    "calibrate": (
        "calibrate",
        "calibrate camera, turntable, lights, light probe and normals from a session",
    ),
    "report": ("report", "an HTML report (or PNG contact sheet) of a session"),
    "run": (
        "run",
        "the whole job on one session: capture, process, calibrate, reconstruct, report",
    ),
    "init": ("setup", "write a commented rig.toml and plan.toml for a new bench"),
    "doctor": ("setup", "check a bench: config, ports, identities, camera, disk"),
    "validate": (
        "validate",
        "leave-K-lights-out relighting error beside Lambertian photometric stereo",
    ),
}
#: the command modules, in the order of `COMMANDS`
MODULES: list[str] = list(dict.fromkeys(module for module, _ in COMMANDS.values()))

__all__ = ["COMMANDS", "MODULES", "sessions_dir"]
