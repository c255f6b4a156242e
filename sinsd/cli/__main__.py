"""``python -m sinsd.cli``: the ``sinsd`` command line."""

import sys

from sinsd.cli import main

sys.exit(main())
