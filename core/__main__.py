"""``python -m core <verb>``; see ``core/cli.py``."""

import sys

from .cli import main

sys.exit(main())
