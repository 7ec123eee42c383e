"""What the ``sgdisc`` commands share: the error convention, argument helpers and the compilation cache.

The convention (``Parser``, ``report``, ``sgdisc.cli.main``): a user error -- a bad value, a missing
or unreadable file -- ends in one line on stderr, ``sgdisc COMMAND: error: KEY: message``, naming the
key, flag or file, and exit code 2; with ``--json`` the same as {"error": ..., "key": ...} on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys

__all__ = ["Parser", "report", "error_key", "join_negative_numbers", "compilation_cache_dir",
           "enable_compilation_cache", "finite", "add_json", "add_max_memory_gb"]

JSON_FLAG = [False]  # set by sgdisc.cli.main from its argv (argparse errors come before the parsed args)


class Parser(argparse.ArgumentParser):
    """argparse with the house error convention: one line on stderr (no usage block), exit 2, and
    with --json a JSON object {"error", "key"} on stdout."""

    def error(self, message):
        m = re.match(r"argument ([^:]+):", message)
        key = m.group(1).split("/")[-1] if m else None
        report(self.prog, message, key, JSON_FLAG[0])
        raise SystemExit(2)


def error_key(message: str):
    """The key a message names first: 'section.key: ...', '--flag: ...' or 'name: ...' (None if none)."""
    m = re.match(r"\s*(--?[A-Za-z][\w-]*|[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*(?:\[\d+\])?)\s*:", message)
    return m.group(1) if m else None


def report(prog: str, message: str, key, as_json: bool) -> None:
    """The error line on stderr (and the JSON object on stdout with --json)."""
    message = " ".join(str(message).split())  # one line
    print(f"{prog}: error: {message}", file=sys.stderr)
    if as_json:
        print(json.dumps({"error": message, "key": key}))


def join_negative_numbers(argv: list[str]) -> list[str]:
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


def compilation_cache_dir():
    """Where the persistent XLA cache lives: ``$SGDISC_JAX_CACHE`` or ``~/.cache/sgdisc/jax``;
    None when ``SGDISC_NO_COMPILE_CACHE`` is set to a non-empty value other than 0."""
    if os.environ.get("SGDISC_NO_COMPILE_CACHE", "").strip() not in ("", "0"):
        return None
    return os.environ.get("SGDISC_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "sgdisc", "jax"))


def enable_compilation_cache():
    """Persist XLA executables between runs so that a repeated CLI call skips compilation
    (every program is stored: min compile time 0 s, no minimum entry size). Returns the cache
    directory, or None when the cache is off (``SGDISC_NO_COMPILE_CACHE=1``) or unusable."""
    import jax

    cache = compilation_cache_dir()
    if cache is None:
        return None
    try:
        os.makedirs(cache, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    except (OSError, AttributeError):  # read-only home or an older jax: run uncached
        return None
    return cache


def finite(name: str, value: float) -> float:
    """``value``, or ValueError naming ``name`` if it is not a finite number."""
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number")
    return value


def add_json(p, help: str = "print one JSON object instead of a summary") -> None:
    """``--json``: machine-readable output (errors too: {"error", "key"} on stdout)."""
    p.add_argument("--json", action="store_true", help=help)


def add_max_memory_gb(p, what: str = "the plan") -> None:
    """``--max-memory-gb``: the memory limit of the command's plan (sgdisc.plan.default_limits)."""
    p.add_argument("--max-memory-gb", type=float, default=None,
                   help=f"memory limit of {what} [GiB] (default: half of this machine's memory)")
