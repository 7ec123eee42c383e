"""Deprecated alias of ``sgdisc.cli.fit`` (the command line is one package, ``sgdisc.cli``); kept for one release."""

import sys
import warnings

from .cli import fit as _module

warnings.warn("sgdisc.fit_cli is deprecated: use sgdisc.cli.fit", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _module
