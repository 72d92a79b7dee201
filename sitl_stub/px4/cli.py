"""``sitl-stub --autopilot px4``: options and the run of the PX4 personality over DDS.

Importing this module loads no cyclonedds (``sitl-stub`` builds its parser from it on every run);
:func:`run` imports the DDS side when the personality starts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import signal
import sys
from typing import TYPE_CHECKING, Any

from mavio import eventloop
from mixers.errors import ConfigError, DesignError
from mixers.scenario import load_scenario

from .vehicle import Px4Vehicle, Px4VehicleConfig

if TYPE_CHECKING:
    from ddsio import DdsRecorder

    from .peer import PeerConfig

__all__ = ["DEFAULT_SCENARIO", "add_arguments", "run"]

#: ``python -m sitl_stub.px4`` flies this when given no scenario.
DEFAULT_SCENARIO = "px4_hover_fault"
#: Options of the default (#139) vehicle that mean nothing to this personality (it speaks DDS, not MAVLink).
_FOREIGN_OPTIONS = ("telemetry_hz", "highres_imu", "start_disarmed", "signing_key", "scripts_dir",
                    "param")
_RATE_OPTIONS = {"vehicle_odometry": 100.0, "vehicle_attitude": 50.0, "vehicle_status": 5.0,
                 "vehicle_local_position": 50.0, "vehicle_angular_velocity": 0.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options only ``--autopilot px4`` reads (``--speedup``, ``--oracle``, ``--lockstep`` and ``--duration``
    are shared)."""
    group = parser.add_argument_group("PX4 personality over uXRCE-DDS (--autopilot px4)")
    group.add_argument("--release", default="1.16", help="PX4 release whose messages to speak: 1.15, 1.16 "
                                                         "(default), 1.17 or 1.18")
    group.add_argument("--domain-id", type=int, default=0, help="DDS domain (PX4's UXRCE_DDS_DOM_ID), default 0")
    group.add_argument("--namespace", default="", help="topic namespace (PX4's uxrce_dds_client -n), default none")
    group.add_argument("--loopback", action="store_true",
                       help="keep DDS traffic on lo (tests, local runs); else Cyclone's CYCLONEDDS_URI")
    group.add_argument("--record", default=None, metavar="PATH", help="record every DDS sample in and out to PATH")
    for base, default_hz in _RATE_OPTIONS.items():
        option = "--" + base.removeprefix("vehicle_").replace("_", "-") + "-hz"
        group.add_argument(option, dest=base, type=float, default=default_hz, metavar="HZ",
                           help=f"fmu/out/{base} rate, 0 leaves it out (default {default_hz:g})")
    group.add_argument("--altitude-m", type=float, default=10.0, metavar="M",
                       help="start hovering this high, armed, PX4's controllers holding it (default 10)")
    group.add_argument("--pilot-offboard", action="store_true",
                       help="play the pilot at the ground station: switch to offboard once the companion's "
                            "heartbeat has run 1.2 s")
    group.add_argument("--planner-hz", type=float, default=0.0, metavar="HZ",
                       help="stand in for the user's planner: publish level attitude setpoints holding the start "
                            "altitude on rt/[NS/]companion/attitude_setpoint at HZ (default 0: none)")


def run(args: argparse.Namespace) -> int:
    """Fly the personality; prints ``ready {json}``, then ``summary {json}`` at the end. Exit 0 or 2."""
    for name in _FOREIGN_OPTIONS:
        if getattr(args, name, None):
            print(f"sitl-stub: --{name.replace('_', '-')} is not supported with --autopilot px4", file=sys.stderr)
            return 2
    from ddsio import DdsLink, DdsRecorder
    from ddsio.errors import DdsConfigError, RecordFormatError, RecordPathError

    from .peer import PeerConfig

    recorder = None
    try:
        scenario = load_scenario(args.scenario)
        vehicle = Px4Vehicle(scenario, Px4VehicleConfig(release=args.release, altitude_m=args.altitude_m,
                                                        oracle=args.oracle, pilot_offboard=args.pilot_offboard))
        config = PeerConfig(release=args.release, domain_id=args.domain_id, namespace=args.namespace,
                            rates_hz={base: getattr(args, base) for base in _RATE_OPTIONS}, speedup=args.speedup,
                            planner_hz=args.planner_hz, lockstep=bool(args.lockstep))
        config.check(scenario.rate_hz)
        DdsLink(domain_id=config.domain_id, namespace=config.namespace, release=config.release)  # checks only
        if args.record:
            recorder = DdsRecorder(args.record)
    except (ConfigError, DesignError, DdsConfigError, RecordPathError, RecordFormatError) as exc:
        print(f"sitl-stub: configuration error: {exc}", file=sys.stderr)
        return 2
    gc.freeze()  # as companion run: what was built lives as long as the process
    with recorder if recorder is not None else contextlib.nullcontext():
        summary = eventloop.run(_serve(args, vehicle, config, recorder))
    print("summary", json.dumps(summary), flush=True)
    return 0


async def _serve(args: argparse.Namespace, vehicle: Px4Vehicle, config: PeerConfig,
                 recorder: DdsRecorder | None) -> dict[str, Any]:
    from ddsio import DdsLink, loopback_config

    from .peer import Px4Peer

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with DdsLink(domain_id=config.domain_id, namespace=config.namespace, release=config.release,
                       config=loopback_config() if args.loopback else None, recorder=recorder) as link:
        peer = Px4Peer(link, config, vehicle)
        print("ready", json.dumps({"topics": peer.topics(), "boot_us": peer.boot_us}), flush=True)
        await peer.run(stop, args.duration)
        return peer.summary()
