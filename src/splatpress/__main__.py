"""``python -m splatpress``: the command line of :mod:`splatpress.cli`."""

import sys

from splatpress.cli import main

# guarded: the worker processes of ``--workers`` import the main module again, and must not run the command
if __name__ == "__main__":
    sys.exit(main())
