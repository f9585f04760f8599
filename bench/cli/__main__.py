"""``python -m bench.cli``: the same as the ``bench`` command."""

import sys

from bench.cli import main

if __name__ == "__main__":
    sys.exit(main())
