"""``python -m sitl_stub.px4``: ``sitl-stub --autopilot px4``, flying ``px4_hover_fault`` unless told otherwise."""

import sys

from sitl_stub.cli import main

from .cli import DEFAULT_SCENARIO

argv = sys.argv[1:]
if not any(arg == "--scenario" or arg.startswith("--scenario=") for arg in argv):
    argv = ["--scenario", DEFAULT_SCENARIO, *argv]
sys.exit(main(["--autopilot", "px4", *argv]))
