"""``python -m swordblock_addon ...``: the headless pipeline (see cli.py)."""

import os
import sys

from .cli import main

python = os.path.splitext(os.path.basename(sys.executable))[0] or "python"
sys.exit(main(prog=f"{python} -m {__package__}"))
