"""``python -m lab results ...``: the results page, from a checkout (:mod:`lab.cli`)."""

import sys

from lab.cli import main

if __name__ == "__main__":
    sys.exit(main())
