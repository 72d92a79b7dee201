"""``python -m companion`` runs the ``companion`` command line."""

import sys

from .cli import main

sys.exit(main())
