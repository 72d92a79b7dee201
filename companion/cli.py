"""companion: MAVLink companion service running discrete adaptive control allocation.

Subcommands: design, simulate (offline), run (the service), replay, demo, bench.

Exit status: 0 on success, 2 for bad input (the message names the key and the
value), 1 when a check fails (e.g. a replay mismatch).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import logging
import signal
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from mavio import eventloop
from mixers.errors import ConfigError, DesignError
from mixers.fields import load_yaml_mapping
from mixers.geometry import effectiveness_matrix, load_frame
from mixers.scenario import Scenario, load_scenario, resolve_scenario_path
from mixers.design import make_design
from mixers.references import ConstantReference, sample

from .checkpoint import write_atomic
from .config import ServiceConfig, check_connect, load_config
from .simulation import simulate
from .trajectory import plot_trajectory

log = logging.getLogger("companion")

#: Section IV of the paper: the design conventions ``companion design FRAME`` uses.
PAPER_RATE_HZ = 10.0
PAPER_CONTINUOUS_A = [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
PAPER_REFERENCE_DEG_S = [5.0, 5.0, 5.0]
PAPER_DURATION_S = 60.0


class JsonLogFormatter(logging.Formatter):
    """One JSON object per record: ``{"time": ..., "level": ..., "logger": ..., "message": ...}``."""

    def format(self, record: logging.LogRecord) -> str:
        entry = {"time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S"), "level": record.levelname,
                 "logger": record.name, "message": record.getMessage()}
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry)


def _version() -> str:
    try:
        return metadata.version("adaptive-allocation-companion")
    except metadata.PackageNotFoundError:
        return "unknown"


def _print_json(data: object) -> None:
    print(json.dumps(data, indent=2, allow_nan=False))


def _is_scenario(name_or_path: str) -> bool:
    try:
        path = resolve_scenario_path(name_or_path)
    except ConfigError:
        return False
    return "vehicle" in load_yaml_mapping(path, "scenario")


def cmd_design(args: argparse.Namespace) -> int:
    if _is_scenario(args.target):
        scenario = load_scenario(args.target)
        design = scenario.design()
        source = f"scenario '{args.target}'"
    else:
        frame = load_frame(args.target)
        period_s = 1.0 / args.rate_hz
        steps = int(round(PAPER_DURATION_S * args.rate_hz))
        reference = ConstantReference(value_rad_s=np.deg2rad(np.asarray(args.reference_deg_s, dtype=float)))
        design = make_design(
            M=effectiveness_matrix(frame),
            inertia_kg_m2=frame.inertia_kg_m2,
            period_s=period_s,
            continuous_A=np.asarray(PAPER_CONTINUOUS_A),
            R=np.eye(3),
            reference_r=sample(reference, np.arange(steps) / args.rate_hz, 3),
        )
        source = f"frame '{frame.name}' at {args.rate_hz:g} Hz, constant {args.reference_deg_s} deg/s for {PAPER_DURATION_S:g} s"
    if args.json:
        _print_json(design.as_dict())
        return 0
    np.set_printoptions(precision=6, suppress=False, linewidth=120)
    print(f"design for {source}")
    for name in ("M", "A_r", "B_r", "K1", "K2", "P"):
        print(f"{name} =\n{getattr(design, name)}")
    print(f"r* = {design.r_star:.6g} rad/s, x_r* = {design.x_r_star:.6g} rad/s")
    print(f"m* = {design.m_star:.6g}")
    print(f"eta0_max = {design.eta0_max:.6g}  (learning-rate bound (19))")
    return 0


def _learning_rate_report(scenario: Scenario, eta0: float, eta0_max: float) -> None:
    if not scenario.adaptation.enabled:
        return
    if eta0 >= eta0_max:
        log.warning("eta0 = %.6g is at or above the bound (19) eta0_max = %.6g: running anyway (eta0_override)",
                    eta0, eta0_max)


def cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    design = scenario.design()
    eta0 = scenario.learning_rate(design) if scenario.adaptation.enabled else 0.0
    _learning_rate_report(scenario, eta0, design.eta0_max)
    trajectory = simulate(scenario, design=design)
    summary = {"scenario": scenario.name, "model": scenario.model, **trajectory.summary(eta0=eta0, design=design)}
    if args.trajectory:
        trajectory.write_csv(args.trajectory)
        summary["trajectory"] = str(args.trajectory)
    if args.plot:
        plot_trajectory(trajectory, args.plot, title=f"scenario {scenario.name} (offline, {scenario.model})")
        summary["plot"] = str(args.plot)
    if args.json:
        _print_json(summary)
    else:
        print(f"scenario {scenario.name}: {summary['steps']} steps at {scenario.rate_hz:g} Hz, model {scenario.model}")
        print(f"eta0 = {eta0:.6g} (bound {design.eta0_max:.6g})")
        print(f"rms error = {summary['rms_error_rad_s']:.6g} rad/s, final error = {summary['final_error_rad_s']:.6g} rad/s")
    return 0


def _service_config(args: argparse.Namespace) -> ServiceConfig:
    """Config file (if any), then flags: flags override both the config and the scenario."""
    config = load_config(args.config) if args.config else ServiceConfig()
    changes: dict[str, object] = {}
    if args.scenario:
        changes["scenario"] = args.scenario
    if getattr(args, "connect", None):
        changes["connect"] = check_connect(args.connect, "--connect")
    if getattr(args, "tlog", None):
        changes["tlog"] = Path(args.tlog)
    if getattr(args, "checkpoint", None):
        changes["checkpoint"] = dataclasses.replace(config.checkpoint, path=Path(args.checkpoint))
    return config.replace(**changes)


def cmd_run(args: argparse.Namespace) -> int:
    from .service import RunLimits, Service

    config = _service_config(args)
    logging.getLogger().setLevel(args.log_level or config.log_level)
    scenario = load_scenario(config.scenario)
    record = bool(args.trajectory or args.plot or args.summary_json)
    service = Service(config, scenario, limits=RunLimits(max_steps=args.max_steps, duration_s=args.duration),
                      record=record)
    _learning_rate_report(scenario, service.eta0, service.design.eta0_max)

    async def main_async() -> None:
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, service.stop)
        await service.run()

    eventloop.run(main_async())
    trajectory = service.trajectory()
    if trajectory is not None and args.trajectory:
        trajectory.write_csv(args.trajectory)
    if trajectory is not None and args.plot:
        plot_trajectory(trajectory, args.plot, title=f"scenario {scenario.name} (live, over MAVLink)")
    summary = service.summary()
    if args.summary_json:
        write_atomic(Path(args.summary_json), json.dumps(summary, indent=2))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from .replay import replay_tlog

    config = _service_config(args)
    report = replay_tlog(args.log, config, load_scenario(config.scenario))
    if args.json:
        _print_json(report.as_dict())
    else:
        print(f"{args.log}: {report.records} records, {report.samples} rate samples, "
              f"{report.gaps} gaps (max {report.max_gap_s} s)")
        print(f"commands: {report.commands_recomputed} recomputed, {report.commands_recorded} recorded, "
              f"{report.commands_compared} compared, {report.mismatches} mismatches")
        for mismatch in report.first_mismatches:
            print(f"  mismatch at time_usec {mismatch['time_usec']}: {mismatch['reason']}")
    return 1 if report.mismatches else 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import DemoError, run_demo

    try:
        summary = run_demo(args.scenario, trajectory=Path(args.trajectory) if args.trajectory else None,
                           plot=Path(args.plot) if args.plot else None, tlog=Path(args.tlog) if args.tlog else None)
    except DemoError as exc:
        print(f"companion: demo failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        _print_json(summary)
    else:
        print(f"demo: {summary['steps']} steps over MAVLink (lockstep SITL stub, real UDP sockets)")
        print(f"eta0 = {summary['eta0']:.6g} (bound {summary['eta0_max']:.6g})")
        print(f"rms error = {summary['rms_error_rad_s']:.6g} rad/s, final error = "
              f"{summary['final_error_rad_s']:.6g} rad/s")
        print(f"tlog: {summary['tlog']}  plot: {summary['plot']}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench.processes import BenchError
    from .bench.runner import format_table, run_bench

    if args.json and not Path(args.json).resolve().parent.is_dir():
        print(f"companion: error: --json {args.json}: directory {Path(args.json).resolve().parent} does not exist",
              file=sys.stderr)
        return 2
    try:
        results = run_bench(quick=args.quick)
    except BenchError as exc:
        print(f"companion: bench failed: {exc}", file=sys.stderr)
        return 1
    print(format_table(results))
    if args.json:
        write_atomic(Path(args.json), json.dumps(results, indent=2, allow_nan=False))
    return 0


def _positive(kind: type) -> object:
    """argparse type: a finite number > 0 of ``kind`` (int or float), errors naming the value."""

    what = "whole number" if kind is int else "number"

    def parse(text: str) -> float | int:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} > 0, found {text!r}") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"expected a {what} > 0, found {text!r}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging level (default: the config's log_level for run, else WARNING)")
    parser.add_argument("--log-json", action="store_true",
                        help="log one JSON object per line (time, level, logger, message) for log collectors")
    sub = parser.add_subparsers(dest="command", required=True)

    design = sub.add_parser("design", help="print M, A_r, B_r, K1, K2, P, m* and the eta0 bound")
    design.add_argument("target", metavar="FRAME_OR_SCENARIO", help="frame name/path or scenario name/path")
    design.add_argument("--json", action="store_true", help="print JSON (matrices as lists of rows, SI units)")
    design.add_argument("--rate-hz", type=_positive(float), default=PAPER_RATE_HZ,
                        help="control rate for a frame (default 10, the paper's)")
    design.add_argument("--reference-deg-s", type=float, nargs=3, default=PAPER_REFERENCE_DEG_S,
                        metavar=("P", "Q", "R"), help="constant command envelope for a frame (default 5 5 5)")
    design.set_defaults(func=cmd_design)

    simulate_p = sub.add_parser("simulate", help="run a scenario offline against its plant model")
    simulate_p.add_argument("scenario", metavar="SCENARIO", help="scenario name (e.g. paper) or path")
    simulate_p.add_argument("--json", action="store_true", help="print the summary as JSON")
    simulate_p.add_argument("--trajectory", metavar="OUT.csv", help="write t, x_i, xr_i, u_i per step")
    simulate_p.add_argument("--plot", metavar="OUT.png", help="plot rates, reference model and theta_hat")
    simulate_p.set_defaults(func=cmd_simulate)

    run = sub.add_parser("run", help="run the service beside an autopilot")
    run.add_argument("--config", metavar="CONFIG.yaml", help="deployment settings (see companion.config)")
    run.add_argument("--scenario", metavar="SCENARIO", help="scenario name or path (overrides the config)")
    run.add_argument("--connect", metavar="URL", help="link URL, e.g. udpin://0.0.0.0:14540 (overrides the config)")
    run.add_argument("--tlog", metavar="PATH", help="record every packet in and out to this .tlog")
    run.add_argument("--checkpoint", metavar="PATH", help="theta_hat checkpoint file (overrides the config)")
    run.add_argument("--max-steps", type=_positive(int), metavar="N", help="stop after answering N samples")
    run.add_argument("--duration", type=_positive(float), metavar="S", help="stop after S seconds")
    run.add_argument("--trajectory", metavar="OUT.csv", help="write t, x_i, xr_i, u_i per step at exit")
    run.add_argument("--plot", metavar="OUT.png", help="plot the run at exit")
    run.add_argument("--summary-json", metavar="OUT.json", help="write the run's metrics at exit")
    run.set_defaults(func=cmd_run)

    replay = sub.add_parser("replay", help="feed a .tlog through the controller; exit 1 on any mismatch")
    replay.add_argument("log", metavar="LOG.tlog")
    replay.add_argument("--config", metavar="CONFIG.yaml")
    replay.add_argument("--scenario", metavar="SCENARIO", help="scenario the log was flown with (default: config's)")
    replay.add_argument("--json", action="store_true", help="print the report as JSON")
    replay.set_defaults(func=cmd_replay)

    demo = sub.add_parser("demo", help="fly a scenario: SITL stub + companion on loopback, lockstep")
    demo.add_argument("--scenario", default="paper", metavar="SCENARIO", help="default: paper")
    demo.add_argument("--json", action="store_true", help="print the summary as JSON")
    demo.add_argument("--trajectory", metavar="OUT.csv", help="t, x_i, xr_i, u_i per step")
    demo.add_argument("--plot", metavar="OUT.png", help="default: companion-demo/demo.png")
    demo.add_argument("--tlog", metavar="OUT.tlog", help="default: companion-demo/demo.tlog")
    demo.set_defaults(func=cmd_demo)

    bench = sub.add_parser("bench", help="speed figures: allocator step, loop latency against peers, simulation")
    bench.add_argument("--quick", action="store_true", help="short runs (under 2 minutes in all), same keys")
    bench.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON (times in us)")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonLogFormatter() if args.log_json else
                         logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=args.log_level or "WARNING", handlers=[handler])
    try:
        return args.func(args)
    except (ConfigError, DesignError, OSError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
