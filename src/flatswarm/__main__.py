"""``python -m flatswarm``."""

import sys

from .cli import main

sys.exit(main())
