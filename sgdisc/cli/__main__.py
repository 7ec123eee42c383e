"""``python -m sgdisc.cli``: the ``sgdisc`` command."""

import sys

from . import main

sys.exit(main())
