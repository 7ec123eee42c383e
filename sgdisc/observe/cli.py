"""Deprecated alias of ``sgdisc.cli.observe`` (the command line is one package, ``sgdisc.cli``); kept for one release."""

import sys
import warnings

from ..cli import observe as _module

warnings.warn("sgdisc.observe.cli is deprecated: use sgdisc.cli.observe", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _module
