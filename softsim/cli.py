"""The ``softsim`` command line.

Each feature module that owns a sub-command exposes ``add_cli(subparsers)``, which registers its parser
and sets ``func`` on it; this file only wires them together, importing each module lazily so that
``softsim --help`` stays fast and a missing optional dependency affects only its own sub-command.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, sub-commands it registers). Modules are imported when the parser is built.
_COMMAND_MODULES = (
    "softsim.demo",
    "softsim.datagen",
    "control.train_cli",
    "scenes.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="softsim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name is not None and name.startswith(err.name):
                continue  # that feature is not part of this installation
            raise
        module.add_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``softsim`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"softsim {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
