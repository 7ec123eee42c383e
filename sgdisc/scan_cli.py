"""Deprecated alias of ``sgdisc.cli.scan`` (the command line is one package, ``sgdisc.cli``); kept for one release."""

import sys
import warnings

from .cli import scan as _module

warnings.warn("sgdisc.scan_cli is deprecated: use sgdisc.cli.scan", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _module
