"""``python -m bench.cli.docs``: regenerate the documentation's generated pages and blocks."""

import sys

from bench.cli.docs import main

if __name__ == "__main__":
    sys.exit(main())
