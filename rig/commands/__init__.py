"""Subcommand modules of the `rig` CLI, in the order `rig --help` lists them.

Add a module here (one name per line) with a ``register(subparsers)`` function.
"""

MODULES: list[str] = [
    "devices",
    "capture",
    "reconstruct",
    "calibrate",
    "report",
    "run",
    "setup",
]
