"""Deprecated alias of ``sgdisc.cli.disc`` (the command line is one package, ``sgdisc.cli``); kept for one release."""

import sys
import warnings

from .cli import disc as _module

warnings.warn("sgdisc.disc_cli is deprecated: use sgdisc.cli.disc", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _module
