"""``python -m nistbench.cli``: the ``nistbench`` command."""

import sys

from nistbench.cli import app

sys.exit(app())
