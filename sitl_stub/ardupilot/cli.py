"""``sitl-stub --autopilot ardupilot``: options and the run of the ArduPilot personality."""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import signal
import sys
from pathlib import Path

from mavio import eventloop
from mavio.errors import LinkConfigError
from mixers.errors import ConfigError, DesignError
from mixers.scenario import load_scenario

from .endpoint import ArduPilotEndpoint
from .vehicle import DEFAULT_PARAMETERS, ArduPilotConfig, ArduPilotVehicle

__all__ = ["add_arguments", "run"]

#: Options of the default (#139) vehicle that mean nothing to this personality.
_FOREIGN_OPTIONS = ("lockstep", "telemetry_hz", "highres_imu", "start_disarmed")


def _parameter(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or name not in DEFAULT_PARAMETERS:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with NAME one of {', '.join(DEFAULT_PARAMETERS)}, "
                                         f"found {text!r}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: expected a number, found {value!r}") from None
    return name, number


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 100], found {text!r}") from None
    if not 0.0 < value <= 100.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 100], found {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options only ``--autopilot ardupilot`` reads."""
    group = parser.add_argument_group("ArduPilot personality (--autopilot ardupilot)")
    group.add_argument("--scripts-dir", metavar="DIR",
                       help="ArduPilot scripts directory: every *.lua in it runs (write the bridge there with "
                            "`companion bridge ardupilot --install DIR`); required with --autopilot ardupilot")
    group.add_argument("--oracle", action="store_true",
                       help="mix with the oracle factor table of the true motor effectiveness, ignoring the "
                            "tables the scripts load (the best any allocation could do); with --autopilot px4: "
                            "PX4's own controllers allocate with the true effectiveness")
    group.add_argument("--speedup", type=_speedup, default=1.0, metavar="X",
                       help="ardupilot and px4: simulated seconds per wall second (default 1: real time, as "
                            "SITL's --speedup); "
                            "--duration counts simulated seconds")
    group.add_argument("--param", type=_parameter, action="append", default=[], metavar="NAME=VALUE",
                       help="set an ArduPilot parameter (ATC_RAT_*, MOT_YAW_HEADROOM, SCR_VM_I_COUNT); repeatable")


def _scripts(directory: str) -> tuple[tuple[str, str], ...]:
    folder = Path(directory)
    if not folder.is_dir():
        raise ConfigError(f"--scripts-dir {directory}: not a directory")
    scripts = tuple((path.name, path.read_text(encoding="utf-8")) for path in sorted(folder.glob("*.lua")))
    if not scripts:
        raise ConfigError(f"--scripts-dir {directory}: no *.lua script in it "
                          "(write one with `companion bridge ardupilot --install DIR`)")
    return scripts


async def _serve(vehicle: ArduPilotVehicle, url: str, duration_s: float | None, speedup: float) -> None:
    endpoint = await ArduPilotEndpoint.open(vehicle, url, speedup)
    try:
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, endpoint.stop)
        verb = "listening on" if endpoint.listening else "connected to"
        print(f"sitl-stub: {verb} {endpoint.local_url}", flush=True)
        await endpoint.run(duration_s)
    finally:
        await endpoint.close()


def run(args: argparse.Namespace) -> int:
    """Fly the personality; prints ``sitl-stub: summary {json}`` at the end. Exit 0, 1 or 2."""
    for name in _FOREIGN_OPTIONS:
        if getattr(args, name) not in (None, False):
            print(f"sitl-stub: --{name.replace('_', '-')} is not supported with --autopilot ardupilot", file=sys.stderr)
            return 2
    if args.scripts_dir is None and not args.oracle:
        print("sitl-stub: --scripts-dir DIR is required with --autopilot ardupilot (or --oracle)", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
        scripts = _scripts(args.scripts_dir) if args.scripts_dir is not None else ()
        config = ArduPilotConfig(system_id=args.system_id, scripts=scripts, oracle=args.oracle,
                                 parameters=dict(args.param))
        vehicle = ArduPilotVehicle(scenario, config)
    except (ConfigError, DesignError, ValueError, OSError) as exc:
        print(f"sitl-stub: configuration error: {exc}", file=sys.stderr)
        return 2
    gc.freeze()  # as companion run: what was built lives as long as the process; no collector passes over it
    try:
        eventloop.run(_serve(vehicle, args.connect, args.duration, args.speedup))
    except LinkConfigError as exc:
        print(f"sitl-stub: --connect: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-stub: cannot open {args.connect}: {exc}", file=sys.stderr)
        return 1
    summary = {
        **vehicle.statistics.as_dict(),
        "time_s": vehicle.time_s,
        "oracle": args.oracle,
        "scripts": [{"name": s.name, "running": s.running, "stop_reason": s.stop_reason,
                     "max_instructions": max(s.instruction_counts, default=0),
                     "live_memory_kb": round(s.live_memory_kb(), 1)}
                    for s in vehicle.scripts],
        "factor_loads": vehicle.environment.motors_dynamic.loads,
        "queue_dropped": vehicle.environment.mavlink.dropped,
    }
    print(f"sitl-stub: summary {json.dumps(summary)}", flush=True)
    return 0
