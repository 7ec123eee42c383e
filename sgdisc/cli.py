"""The ``sgdisc`` command line. Each stage registers its sub-commands here."""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that provide ``add_parser(subparsers)``; each sub-parser sets ``func(args) -> int``.
_SUBCOMMAND_MODULES = (
    "sgdisc.disc_cli",
    "sgdisc.observe.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sgdisc",
        description="Self-gravitating protostellar discs: steady Q=2 models, images, ALMA observations.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _SUBCOMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name or (exc.name and name.startswith(exc.name)):
                continue  # stage not installed yet
            raise
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: one line naming the parameter, non-zero exit
        print(f"sgdisc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
