"""``python -m mapreplay ...``: the ``mapreplay`` command."""

import sys

from mapreplay.cli import main

if __name__ == "__main__":
    sys.exit(main())
