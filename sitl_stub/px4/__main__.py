"""``python -m sitl_stub.px4`` runs the PX4 DDS peer (:mod:`sitl_stub.px4.peer`)."""

import sys

from .peer import main

sys.exit(main())
