"""Deprecated alias of ``sgdisc.cli.run`` (the command line is one package, ``sgdisc.cli``); kept for one release."""

import sys
import warnings

from .cli import run as _module

warnings.warn("sgdisc.run_cli is deprecated: use sgdisc.cli.run", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _module
