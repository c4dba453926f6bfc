"""``python -m swordblock_addon ...``: the headless pipeline (see cli.py)."""

import sys

from .cli import main

sys.exit(main())
