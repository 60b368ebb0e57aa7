"""The `rig` command: a thin dispatcher over the subcommand modules in `rig.commands`.

Each module in ``rig.commands.MODULES`` has ``register(subparsers)``, which adds its parser(s)
and sets ``func(args) -> int``. ``main(argv=None) -> int`` is what tests call. `main` imports
only the module of the command asked for (`rig.commands.COMMANDS`); the others are listed by
their one-line help, so ``rig --help`` and ``rig CMD --help`` start quickly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from rig import __version__
from rig.commands import COMMANDS, MODULES
from rig.errors import RigError
from rig.progress import end_bars


def build_parser(command: str | None = "") -> argparse.ArgumentParser:
    """The parser of every command (``command=""``, the default), or of ``command`` alone with the
    others listed by their help (None: no command module at all, for ``rig --help``)."""
    parser = argparse.ArgumentParser(
        prog="rig",
        description="Acquisition-rig controller and sparse BRDF capture pipeline.",
    )
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = MODULES if command == "" else [COMMANDS[command][0]] if command in COMMANDS else []
    for name in modules:
        importlib.import_module(f"rig.commands.{name}").register(sub)
    for name, (_, text) in COMMANDS.items():
        if name not in sub.choices:  # listed, not built
            sub.add_parser(name, help=text)
    parser.set_defaults(rig_main=main)  # `rig run` runs its steps through main
    _describe(parser)
    return parser


def _describe(parser: argparse.ArgumentParser) -> None:
    """A subcommand without a description of its own gets its one-line help as a sentence."""
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        helps = {a.dest: a.help for a in action._choices_actions}
        for name, sub in action.choices.items():
            text = helps.get(name)
            if sub.description is None and text:
                sub.description = text[0].upper() + text[1:] + "."
            _describe(sub)


def _command_in(argv: list[str]) -> str | None:
    """The command word of ``argv``: its first word that is not an option (-v, --version)."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_in(argv))
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except RigError as exc:
        end_bars()  # the error starts a line of its own, never after a progress bar
        print(f"rig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        end_bars()
        print(f"rig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
