"""``python -m nnwarp``: the same command line as ``nnwarp``."""

import sys

from nnwarp.cli import main

if __name__ == "__main__":
    sys.exit(main())
