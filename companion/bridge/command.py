"""``companion bridge``: put an autopilot-side bridge in place (today: ``ardupilot --install DIR``)."""

from __future__ import annotations

import argparse
from typing import Any

from mixers.geometry import load_frame
from mixers.scenario import load_scenario

from .ardupilot.install import install_script, parameter_lines

__all__ = ["add_bridge_parser", "cmd_bridge"]


def add_bridge_parser(sub: Any) -> None:
    """Add ``bridge ardupilot --install DIR [--frame F | --scenario S]`` to the CLI's subparsers."""
    bridge = sub.add_parser("bridge", help="install the autopilot side of a bridge (ArduPilot Lua script)")
    autopilots = bridge.add_subparsers(dest="autopilot", required=True)
    ardupilot = autopilots.add_parser(
        "ardupilot",
        help="write the Lua bridge script with a frame's nominal factor table and print the parameters to set",
        description="Write aac_bridge.lua (the frame's nominal factor table filled in) into DIR, ArduPilot's "
                    "scripts directory, and print the ArduPilot parameters to set.",
    )
    ardupilot.add_argument("--install", required=True, metavar="DIR", help="ArduPilot scripts directory to write into")
    which = ardupilot.add_mutually_exclusive_group()
    which.add_argument("--frame", metavar="FRAME", help="frame name or path (default: the scenario's, else hex_x)")
    which.add_argument("--scenario", metavar="SCENARIO", help="take the frame of this scenario")
    ardupilot.set_defaults(func=cmd_bridge)


def cmd_bridge(args: argparse.Namespace) -> int:
    """Install the ArduPilot script; exit 0, or raise ConfigError/OSError (the CLI prints it, exit 2)."""
    if args.scenario is not None:
        frame = load_scenario(args.scenario).frame
    else:
        frame = load_frame(args.frame or "hex_x")
    path = install_script(args.install, frame)
    print(f"wrote {path} ({frame.name}, {frame.motor_count} motors, nominal factor table)")
    print("set these ArduPilot parameters, then reboot:")
    for line in parameter_lines(frame):
        print(f"  {line}")
    return 0
