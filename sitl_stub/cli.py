"""``sitl-stub``: a simulated multirotor that speaks MAVLink, for flying the companion without hardware.

Exit status: 0 after ``--duration`` or on SIGINT/SIGTERM, 2 for a usage or
configuration error (the message names the option or scenario key) and when the
link cannot be opened (an ``OSError``, as for ``companion``).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import logging
import signal
import sys
from collections.abc import Sequence

from mavio import eventloop
from mavio.errors import LinkConfigError
from mavio.logsetup import LOG_LEVELS, configure_logging
from mavio.signing import SigningGuard, load_signing_key
from mixers.errors import ConfigError, DesignError
from mixers.fields import number_option
from mixers.scenario import load_scenario
from sitl_stub.ardupilot import cli as ardupilot_cli
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.px4 import cli as px4_cli
from sitl_stub.vehicle import FALLBACK_TIMEOUT_RANGE_S, MAX_TELEMETRY_HZ, Vehicle, VehicleConfig

__all__ = ["build_parser", "main"]

_log = logging.getLogger(__name__)

DEFAULT_CONNECT = "udpin://127.0.0.1:14540"


_duration = number_option(low=0.0, low_open=True)
_telemetry_hz = number_option(low=0.0, high=MAX_TELEMETRY_HZ, low_open=True)
_fallback_timeout = number_option(low=FALLBACK_TIMEOUT_RANGE_S[0], high=FALLBACK_TIMEOUT_RANGE_S[1])
_system_id = number_option(low=1, high=255, integer=True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sitl-stub",
        description=(
            "Simulated multirotor (rate plant of a scenario) that speaks MAVLink like a PX4 autopilot: "
            "ATTITUDE telemetry out, SET_ACTUATOR_CONTROL_TARGET normalised motor commands in, motor "
            "effectiveness set by the scenario's faults, SIM_MOTi_EFF parameters or MAV_CMD_INJECT_FAILURE. "
            "With --autopilot ardupilot: like ArduCopter instead (400 Hz rate PIDs, matrix mixer, Lua scripts "
            "from --scripts-dir, e.g. the bridge of `companion bridge ardupilot --install DIR`). With --autopilot "
            "px4: like PX4 1.15+ behind its uXRCE-DDS agent (DDS topics of one release, offboard direct_actuator, "
            "its own controllers and failsafe)."
        ),
    )
    parser.add_argument("--autopilot", choices=("px4-1.13", "px4", "ardupilot"), default="px4-1.13",
                        help="personality: px4-1.13 (default: PX4 <= 1.13 over MAVLink, SET_ACTUATOR_CONTROL_TARGET "
                             "in), px4 (PX4 1.15+ over DDS, ActuatorMotors in, see --release) or ardupilot "
                             "(ArduPilot rate loop and matrix mixer, Lua bridge script, see --scripts-dir)")
    parser.add_argument("--scenario", required=True, metavar="SCENARIO",
                        help="shipped scenario name (e.g. paper) or path to a scenario YAML file")
    parser.add_argument("--connect", default=DEFAULT_CONNECT, metavar="URL",
                        help="link URL: udpin://HOST:PORT (PORT 0 picks a free one), udpout://HOST:PORT, "
                             "tcp://HOST:PORT, tcpin://HOST:PORT or serial://DEVICE?baud=N "
                             f"(default {DEFAULT_CONNECT})")
    parser.add_argument("--lockstep", action="store_true", default=None,
                        help="advance one control period per actuator command and answer with the new "
                             "ATTITUDE at once (default: real time, one period per period of wall clock); "
                             "px4: while the companion flies, wait up to 0.1 s for the ActuatorMotors answering "
                             "each rate sample before the next step")
    parser.add_argument("--duration", type=_duration, metavar="S",
                        help="stop after S seconds: simulated seconds with --lockstep, wall seconds in "
                             "real time (default: run until SIGINT/SIGTERM)")
    parser.add_argument("--telemetry-hz", type=_telemetry_hz, metavar="N",
                        help="ATTITUDE rate in real time, at most the scenario's rate_hz and "
                             f"{MAX_TELEMETRY_HZ:g} Hz (default: rate_hz; lockstep sends one sample per step)")
    parser.add_argument("--highres-imu", action="store_true", default=None,
                        help="also send HIGHRES_IMU (gyro, rad/s) with every ATTITUDE")
    parser.add_argument("--fallback-timeout", type=_fallback_timeout, default=0.5, metavar="S",
                        help="real time only: after S seconds without actuator commands the built-in rate "
                             "controller takes over (initial SIM_FALLBACK_S; default 0.5)")
    parser.add_argument("--system-id", type=_system_id, default=1, metavar="N",
                        help="MAVLink system id of the vehicle (default 1; component id is 1)")
    parser.add_argument("--start-disarmed", action="store_true", default=None,
                        help="start disarmed: actuator commands are ignored until MAV_CMD_COMPONENT_ARM_DISARM "
                             "(default: start armed)")
    parser.add_argument("--signing-key", metavar="PATH",
                        help="MAVLink 2 signing key file (32 bytes, or a passphrase hashed with sha256 as "
                             "MAVProxy does; mode 600): sign every packet, refuse unsigned or badly signed ones")
    parser.add_argument("--log-level", default="WARNING", type=str.upper, choices=LOG_LEVELS,
                        help="logging level on stderr (default WARNING)")
    ardupilot_cli.add_arguments(parser)
    px4_cli.add_arguments(parser)
    return parser


def _make_vehicle(args: argparse.Namespace) -> Vehicle:
    scenario = load_scenario(args.scenario)
    config = VehicleConfig(
        system_id=args.system_id,
        lockstep=bool(args.lockstep),
        telemetry_hz=args.telemetry_hz,
        highres_imu=bool(args.highres_imu),
        fallback_timeout_s=args.fallback_timeout,
        start_armed=not args.start_disarmed,
    )
    return Vehicle(scenario, config)


async def _serve(vehicle: Vehicle, url: str, duration_s: float | None, signing: SigningGuard | None) -> None:
    endpoint = await StubEndpoint.open(vehicle, url, signing=signing)
    async with endpoint:
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, endpoint.stop)
        verb = "listening on" if endpoint.listening else "connected to"
        print(f"sitl-stub: {verb} {endpoint.local_url}", flush=True)
        try:
            await endpoint.run(duration_s)
        finally:
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(signum)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the stub; returns the exit status (see the module docstring)."""
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level)
    if args.autopilot == "ardupilot":
        return ardupilot_cli.run(args)
    if args.autopilot == "px4":
        return px4_cli.run(args)
    try:
        vehicle = _make_vehicle(args)
    except (ConfigError, DesignError) as exc:
        print(f"sitl-stub: configuration error: {exc}", file=sys.stderr)
        return 2
    try:
        signing = None if args.signing_key is None else SigningGuard(load_signing_key(args.signing_key,
                                                                                      "--signing-key"))
    except LinkConfigError as exc:
        print(f"sitl-stub: {exc}", file=sys.stderr)
        return 2
    gc.freeze()  # as companion run: what was built lives as long as the process; no collector passes over it
    try:
        eventloop.run(_serve(vehicle, args.connect, args.duration, signing))
    except LinkConfigError as exc:
        print(f"sitl-stub: --connect: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-stub: cannot open {args.connect}: {exc}", file=sys.stderr)
        return 2  # as companion: an OSError (port in use, no such device) is a usage error
    return 0


if __name__ == "__main__":
    sys.exit(main())
