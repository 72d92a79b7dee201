"""``python -m sitl_stub`` runs the ``sitl-stub`` command line."""

import sys

from .cli import main

sys.exit(main())
