"""The ``sgdisc`` command line: one module per command in this package (``disc`` and ``max-mdot``,
``observe``, ``scan``, ``run``, ``fit``), sharing ``sgdisc.cli.common``: argument helpers and the
error convention (one line on stderr naming the key, exit 2). Each module provides
``add_parser(subparsers)``; each sub-parser sets ``func(args) -> int``. The old module names
(``sgdisc.disc_cli``, ``sgdisc.observe.cli``, ``sgdisc.scan_cli``, ``sgdisc.run_cli``,
``sgdisc.fit_cli``) are deprecated aliases of these modules."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .common import JSON_FLAG as _JSON_FLAG
from .common import Parser as _Parser
from .common import error_key as _error_key
from .common import join_negative_numbers as _join_negative_numbers
from .common import report as _report

# Modules that provide ``add_parser(subparsers)``; each sub-parser sets ``func(args) -> int``.
_SUBCOMMAND_MODULES = ("sgdisc.cli.disc", "sgdisc.cli.observe", "sgdisc.cli.scan", "sgdisc.cli.run", "sgdisc.cli.fit")


# command -> its module, so that ``sgdisc disc`` imports neither the observe stage nor astropy.wcs
_COMMAND_MODULE = {"disc": "sgdisc.cli.disc", "max-mdot": "sgdisc.cli.disc", "observe": "sgdisc.cli.observe",
                   "scan": "sgdisc.cli.scan", "run": "sgdisc.cli.run", "fit": "sgdisc.cli.fit"}


def build_parser(only=None) -> argparse.ArgumentParser:
    """The full parser, or (``only``: a module name) one with just that module's sub-commands."""
    parser = _Parser(
        prog="sgdisc",
        description="Self-gravitating protostellar discs: steady Q=2 models, images, ALMA observations.",
    )
    parser.add_argument("--version", action="store_true",
                        help="print the version and the compilation cache directory, then exit")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use the persistent XLA compilation cache (also: SGDISC_NO_COMPILE_CACHE=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    added = set()
    for name in (_SUBCOMMAND_MODULES if only is None else (only,)):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name or (exc.name and name.startswith(exc.name)):
                continue  # stage not installed yet
            raise
        if id(mod) in added:  # an old module name, an alias of one already added
            continue
        added.add(id(mod))
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run one command. User errors end in one line on stderr naming the key or file and exit 2
    (with --json also {"error": ..., "key": ...} on stdout): bad values (ValueError), missing,
    unreadable or unwritable files (OSError), truncated files (EOFError, zipfile.BadZipFile),
    MemoryError; Ctrl-C exits 130. Anything else is a bug and keeps its traceback."""
    argv = sys.argv[1:] if argv is None else list(argv)
    _JSON_FLAG[0] = "--json" in argv
    first = next((a for a in argv if not a.startswith("-")), None)  # global flags take no values
    parser = build_parser(_COMMAND_MODULE.get(first))
    try:
        args = parser.parse_args(_join_negative_numbers(argv))
    except SystemExit as exc:  # --help (0) or a usage error (2, reported in one line by _Parser.error)
        return exc.code if isinstance(exc.code, int) else 2
    # compile once, run many: XLA executables persist between calls (sgdisc.disc_cli)
    from .common import compilation_cache_dir, enable_compilation_cache

    if args.no_compile_cache:
        os.environ["SGDISC_NO_COMPILE_CACHE"] = "1"  # also for the stages' own enable calls
    cache = enable_compilation_cache()
    if args.version:
        from .. import __version__

        print(f"sgdisc {__version__}")
        print(f"compilation cache: {cache or 'off'}"
              + ("" if cache or args.no_compile_cache or compilation_cache_dir() is None else " (unusable)"))
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import zipfile

    prog = f"sgdisc {args.command}"
    as_json = bool(getattr(args, "json", False))
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: one line naming the parameter, non-zero exit
        _report(prog, str(exc), _error_key(str(exc)), as_json)
    except OSError as exc:  # files: missing, unreadable, unwritable, a directory where a file was expected
        name = getattr(exc, "filename", None)
        _report(prog, f"{name}: {exc.strerror or exc}" if name else str(exc), name, as_json)
    except (EOFError, zipfile.BadZipFile) as exc:
        _report(prog, f"truncated or corrupt file ({exc})", None, as_json)
    except MemoryError:
        _report(prog, "out of memory (see the plan: sgdisc run --dry-run; limits --max-memory-gb)", None, as_json)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 2
