"""``python -m splatpress``: the command line of :mod:`splatpress.cli`."""

import sys

from splatpress.cli import main

sys.exit(main())
