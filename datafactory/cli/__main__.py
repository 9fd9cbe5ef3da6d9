"""``python -m datafactory.cli``."""

import sys

from datafactory.cli import app

if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
