"""The ``sgdisc`` command line. Each stage registers its sub-commands here."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import sys

# Modules that provide ``add_parser(subparsers)``; each sub-parser sets ``func(args) -> int``.
_SUBCOMMAND_MODULES = (
    "sgdisc.disc_cli",
    "sgdisc.observe.cli",
    "sgdisc.scan_cli",
    "sgdisc.run_cli", "sgdisc.fit_cli")


# command -> its module, so that ``sgdisc disc`` imports neither the observe stage nor astropy.wcs
_COMMAND_MODULE = {"disc": "sgdisc.disc_cli", "max-mdot": "sgdisc.disc_cli", "observe": "sgdisc.observe.cli",
                   "scan": "sgdisc.scan_cli", "run": "sgdisc.run_cli", "fit": "sgdisc.fit_cli"}


class _Parser(argparse.ArgumentParser):
    """argparse with the house error convention: one line on stderr (no usage block), exit 2, and
    with --json a JSON object {"error", "key"} on stdout."""

    def error(self, message):
        m = re.match(r"argument ([^:]+):", message)
        key = m.group(1).split("/")[-1] if m else None
        _report(self.prog, message, key, _JSON_FLAG[0])
        raise SystemExit(2)


_JSON_FLAG = [False]  # set by main() from its argv (argparse errors come before the parsed args)


def _error_key(message: str):
    """The key a message names first: 'section.key: ...', '--flag: ...' or 'name: ...' (None if none)."""
    m = re.match(r"\s*(--?[A-Za-z][\w-]*|[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*(?:\[\d+\])?)\s*:", message)
    return m.group(1) if m else None


def _report(prog: str, message: str, key, as_json: bool) -> None:
    message = " ".join(str(message).split())  # one line
    print(f"{prog}: error: {message}", file=sys.stderr)
    if as_json:
        print(json.dumps({"error": message, "key": key}))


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
    for name in (_SUBCOMMAND_MODULES if only is None else (only,)):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name or (exc.name and name.startswith(exc.name)):
                continue  # stage not installed yet
            raise
        mod.add_parser(sub)
    return parser


def _join_negative_numbers(argv: list[str]) -> list[str]:
    """argparse reads '--mdot -1e-7' as a missing value; pass it on as '--mdot=-1e-7' so that the
    value is rejected with a message naming the parameter instead."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok.startswith("--") and "=" not in tok and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            try:
                float(argv[i + 1])
            except ValueError:
                pass
            else:
                out.append(f"{tok}={argv[i + 1]}")
                i += 2
                continue
        out.append(tok)
        i += 1
    return out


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
    from .disc_cli import compilation_cache_dir, enable_compilation_cache

    if args.no_compile_cache:
        os.environ["SGDISC_NO_COMPILE_CACHE"] = "1"  # also for the stages' own enable calls
    cache = enable_compilation_cache()
    if args.version:
        from . import __version__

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


if __name__ == "__main__":
    sys.exit(main())
