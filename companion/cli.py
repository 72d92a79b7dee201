"""companion: MAVLink companion service running discrete adaptive control allocation.

Subcommands: design, simulate (offline), campaign (many simulations), run (the service), replay,
demo, bridge, bench, identify (per-motor effectiveness from a flight log).

Exit status: 0 on success, 2 for bad input (the message names the key and the
value), 1 when a check fails (e.g. a replay mismatch) or ``run`` lost its link with
``--no-reconnect``.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import gc
import json
import logging
import signal
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from mavio import eventloop
from mavio.errors import LinkConfigError, TlogPathError
from mavio.logsetup import LOG_LEVELS, configure_logging
from mixers.design import make_design
from mixers.errors import ConfigError, DesignError
from mixers.fields import load_yaml_mapping, number_option
from mixers.geometry import effectiveness_matrix, load_frame
from mixers.references import ConstantReference, sample
from mixers.scenario import load_scenario, resolve_scenario_path
from mixers.virtual_inputs import thrust_inputs

from .atomic import write_atomic
from .baselines import first_fault_s, fly_baselines, true_rate_metrics
from .bridge.command import add_bridge_parser
from .config import ServiceConfig, SigningConfig, check_connect, check_output_keys, load_config
from .outputs import DEFAULT_OUTPUT, OUTPUT_NAMES, outputs_help
from .simulation import offline_loop, simulate
from .trajectory import PlottingUnavailableError, plot_trajectory, require_plotting, run_summary

log = logging.getLogger("companion")

#: Section IV of the paper: the design conventions ``companion design FRAME`` uses.
PAPER_RATE_HZ = 10.0
PAPER_CONTINUOUS_A = [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
PAPER_REFERENCE_DEG_S = [5.0, 5.0, 5.0]
PAPER_DURATION_S = 60.0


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
        frame = scenario.frame
        source = f"scenario '{args.target}'"
    else:
        frame = load_frame(args.target)
        period_s = 1.0 / args.rate_hz
        steps = round(PAPER_DURATION_S * args.rate_hz)
        reference = ConstantReference(value_rad_s=np.deg2rad(np.asarray(args.reference_deg_s, dtype=float)))
        design = make_design(
            M=effectiveness_matrix(frame),
            inertia_kg_m2=frame.inertia_kg_m2,
            period_s=period_s,
            continuous_A=np.asarray(PAPER_CONTINUOUS_A),
            R=np.eye(3),
            reference_r=sample(reference, np.arange(steps) / args.rate_hz, 3),
        )
        source = (f"frame '{frame.name}' at {args.rate_hz:g} Hz, "
                  f"constant {args.reference_deg_s} deg/s for {PAPER_DURATION_S:g} s")
    thrust = thrust_inputs(design, frame) if frame.mass_kg is not None else None
    if args.json:
        _print_json({**design.as_dict(), **({} if thrust is None else thrust.as_dict())})
        return 0
    np.set_printoptions(precision=6, suppress=False, linewidth=120)
    print(f"design for {source}")
    for name in ("M", "A_r", "B_r", "K1", "K2", "P"):
        print(f"{name} =\n{getattr(design, name)}")
    print(f"r* = {design.r_star:.6g} rad/s, x_r* = {design.x_r_star:.6g} rad/s")
    print(f"m* = {design.m_star:.6g}")
    print(f"eta0_max = {design.eta0_max:.6g}  (learning-rate bound (19))")
    if thrust is not None:
        print(f"moments_and_thrust: M_T =\n{thrust.M_v}")
        print(f"thrust scale s = {thrust.thrust_scale_per_N:.6g} 1/N "
              f"(s T* = sqrt(m*) at T* = {thrust.thrust_star_N:.6g} N)")
        print(f"m*_T = {thrust.m_star:.6g}, eta0_max_T = {thrust.eta0_max:.6g}  (bound (19'))")
    return 0


def _learning_rate_report(eta0: float, eta0_max: float) -> None:
    if eta0 >= eta0_max > 0.0:
        log.warning("eta0 = %.6g is at or above the bound (19) eta0_max = %.6g: running anyway (eta0_override)",
                    eta0, eta0_max)


def cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    loop = offline_loop(scenario)
    controller = loop[1]
    eta0, eta0_max = controller.allocator.learning_rate, controller.inputs.eta0_max
    _learning_rate_report(eta0, eta0_max)
    trajectory = simulate(scenario, loop=loop)
    summary = {"scenario": scenario.name, "model": scenario.model, "feedback": scenario.control.feedback,
               "allocator": scenario.allocator_name, "axes": controller.inputs.axes,
               **run_summary(trajectory, scenario, controller)}
    if scenario.model == "rigid_body":
        summary["true_rates"] = true_rate_metrics(trajectory, first_fault_s(scenario))
        if not args.no_baselines:
            summary["baselines"] = fly_baselines(scenario)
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
        print(f"eta0 = {eta0:.6g} (bound {eta0_max:.6g})")
        print(f"rms error = {summary['rms_error_rad_s']:.6g} rad/s, "
              f"final error = {summary['final_error_rad_s']:.6g} rad/s")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    from .campaign.results import format_summary, read_table, summary_rows
    from .campaign.runner import progress_stream, run_campaign
    from .campaign.spec import load_campaign

    spec = load_campaign(args.spec)
    if args.case is not None or args.scenario_out is not None:
        if args.case is None or args.scenario_out is None:
            raise ConfigError("--case and --scenario-out: give both (write case N as a scenario file)")
        spec.check_case(args.case)
        write_atomic(Path(args.scenario_out), spec.scenario_yaml(args.case))
        if args.json:
            _print_json({"case": args.case, "scenario": str(args.scenario_out)})
        return 0
    out = Path(args.out) if args.out else Path(f"campaign-{spec.name}")
    run = run_campaign(spec, out, engine=args.engine, workers=args.workers, scheduler=args.scheduler,
                       progress=progress_stream(args.progress))
    summary: dict[str, object] = {"cases": run.cases, "computed_cases": run.computed_cases,
                                  "wall_s": run.wall_s, "cases_per_s": run.cases_per_s,
                                  "results": str(run.results), "engine": args.engine, "workers": args.workers}
    table = read_table(run.results)
    if not args.no_plots:
        from .campaign.plots import PlotsUnavailable, write_plots

        try:
            summary["plots"] = [str(p) for p in write_plots(table, out / "plots")]
        except PlotsUnavailable as exc:
            log.warning("%s; the table is complete", exc)
    if args.json:
        _print_json(summary)
    else:
        print(format_summary(summary_rows(table)))
        print(f"{run.cases} cases ({run.computed_cases} computed now) in {run.wall_s:.1f} s, "
              f"{run.cases_per_s:.1f} cases/s; results: {run.results}")
    return 0


def _service_config(args: argparse.Namespace) -> ServiceConfig:
    """Config file (if any), then flags: flags override both the config and the scenario."""
    config = load_config(args.config) if args.config else ServiceConfig()
    changes: dict[str, object] = {}
    if args.scenario:
        changes["scenario"] = args.scenario
    if getattr(args, "connect", None):
        changes["connect"] = check_connect(args.connect, "--connect")
    if getattr(args, "output", None):
        changes["output"] = args.output
    if getattr(args, "tlog", None):
        changes["tlog"] = Path(args.tlog)
    if getattr(args, "checkpoint", None):
        changes["checkpoint"] = dataclasses.replace(config.checkpoint, path=Path(args.checkpoint))
    if getattr(args, "no_reconnect", False):
        changes["reconnect"] = False
    if getattr(args, "signing_key", None):
        require = config.signing.require if config.signing is not None else True
        changes["signing"] = SigningConfig(key_file=Path(args.signing_key), require=require)
    config = config.replace(**changes)
    if "output" in changes:  # the file's keys against the output the flag chose
        check_output_keys(config, f"config '{args.config}'" if args.config else "config")
    return config


def cmd_run(args: argparse.Namespace) -> int:
    from .service import RunLimits, Service

    config = _service_config(args)
    for option, value in (("--trajectory", args.trajectory), ("--plot", args.plot),
                          ("--summary-json", args.summary_json)):
        if value and not Path(value).resolve().parent.is_dir():
            raise ConfigError(f"{option}: directory '{Path(value).parent}' of '{value}' does not exist")
    logging.getLogger().setLevel(args.log_level or config.log_level)
    scenario = load_scenario(config.scenario)
    record = bool(args.trajectory or args.plot or args.summary_json)
    service = Service(config, scenario, limits=RunLimits(max_steps=args.max_steps, duration_s=args.duration),
                      record=record)
    _learning_rate_report(service.eta0, service.loop.output.eta0_max)

    async def main_async() -> None:
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, service.stop)
        await service.run()

    # What was built so far lives as long as the process: keep it out of the cyclic collector,
    # whose full pass over it (~70 000 objects) took 17 ms, 17 samples at 1 kHz, when it came.
    gc.freeze()
    eventloop.run(main_async())
    trajectory = service.trajectory()
    if trajectory is not None and args.trajectory:
        trajectory.write_csv(args.trajectory)
    if trajectory is not None and args.plot:
        plot_trajectory(trajectory, args.plot, title=f"scenario {scenario.name} (live, over MAVLink)")
    summary = service.summary()
    if args.summary_json:
        write_atomic(Path(args.summary_json), json.dumps(summary, indent=2))
    return service.exit_code


def cmd_replay(args: argparse.Namespace) -> int:
    from .outputs import LOG_TLOG
    from .replay import log_kind, recorded_scenario, replay_log

    config = _service_config(args)
    # The scenario the companion named in the .tlog (for a DDS record: in the same run's .tlog beside it).
    named_in = args.log if log_kind(args.log) == LOG_TLOG else args.tlog
    named = None if args.scenario or named_in is None else recorded_scenario(named_in, config.component_id)
    if named is None:
        scenario = load_scenario(config.scenario)
    else:  # the scenario the log was flown with, whatever the config says
        try:
            scenario = load_scenario(named)
        except ConfigError as exc:
            raise ConfigError(f"{named_in}: recorded with scenario '{named}', not found here ({exc}); "
                              f"give it with --scenario") from exc
        config = config.replace(scenario=named)
    report = replay_log(args.log, config, scenario, tlog=args.tlog)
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
    if args.autopilot == "ardupilot":
        return _demo_ardupilot(args)
    if args.autopilot == "px4":
        return _demo_px4(args)
    from .demo import DemoError, run_demo

    try:
        summary = run_demo(args.scenario or "paper", trajectory=Path(args.trajectory) if args.trajectory else None,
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


def cmd_identify(args: argparse.Namespace) -> int:
    from .identify import identify_logs

    frame = load_frame(args.frame)
    report = identify_logs(Path(args.log), frame, baseline=Path(args.baseline) if args.baseline else None,
                           map_path=Path(args.map) if args.map else None)
    if args.plot:
        from .identify.plot import plot_report

        plot_report(report, args.plot)
    if args.json:
        _print_json(report.as_dict())
    else:
        print(report.text())
    return 0


def _demo_ardupilot(args: argparse.Namespace) -> int:
    from .demo import ARDUPILOT_RUNS, DEFAULT_ARDUPILOT_SCENARIO, DemoError, run_ardupilot_demo

    if args.trajectory or args.plot:
        raise ConfigError("--trajectory and --plot are for --autopilot px4; the ArduPilot demo writes tlogs")
    try:
        result = run_ardupilot_demo(args.scenario or DEFAULT_ARDUPILOT_SCENARIO,
                                    tlog=Path(args.tlog) if args.tlog else None, speedup=args.speedup)
    except DemoError as exc:
        print(f"companion: demo failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        _print_json(result)
        return 0
    print(f"demo: scenario {result['scenario']}, ArduPilot personality + companion --output ardupilot-lua, "
          f"first fault at {result['first_fault_s']:g} s")
    for name, _, _ in ARDUPILOT_RUNS:
        run = result[name]
        print(f"  {name:8s} rms rate error before {run['rms_before_fault_rad_s']:.5f} rad/s, after "
              f"{run['rms_after_fault_rad_s']:.5f} rad/s, {run['tables_sent']} tables sent  tlog: {run['tlog']}")
    if result["gap_closed"] is not None:
        print(f"adapted closes {100.0 * result['gap_closed']:.1f} % of the nominal-oracle gap after the fault")
    return 0


def _demo_px4(args: argparse.Namespace) -> int:
    from .demo import DemoError
    from .px4_demo import DEFAULT_PX4_SCENARIO, PX4_RUNS, run_px4_demo

    if args.trajectory or args.plot or args.tlog:
        raise ConfigError("--trajectory, --plot and --tlog are for --autopilot px4-1.13; the PX4 demo writes DDS "
                          "records (--record)")
    try:
        result = run_px4_demo(args.scenario or DEFAULT_PX4_SCENARIO, record=Path(args.record) if args.record else None,
                              speedup=args.speedup)
    except DemoError as exc:
        print(f"companion: demo failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        _print_json(result)
        return 0
    print(f"demo: scenario {result['scenario']}, the stub's PX4 {result['release']} personality over DDS, "
          f"first fault at {result['first_fault_s']:g} s")
    for name, _, _ in PX4_RUNS:
        run = result[name]
        print(f"  {name:8s} rms rate before {run['rms_before_fault_rad_s']:.4f} rad/s, after "
              f"{run['rms_after_fault_rad_s']:.4f} rad/s, max tilt after {run['max_tilt_after_fault_deg']:.2f} deg, "
              f"max altitude error after {run['max_altitude_error_after_fault_m']:.3f} m  record: {run['record']}")
    return 0


def _positive(kind: type) -> Callable[[str], float | int]:
    """argparse type: a finite number > 0 of ``kind`` (int or float), errors naming the value."""
    return number_option(low=0.0, low_open=True, integer=kind is int)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("--log-level", choices=LOG_LEVELS,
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
    simulate_p.add_argument("--no-baselines", action="store_true",
                            help="rigid body: leave out the same run flown by px4_rate, indi and the oracle "
                                 "(JSON 'baselines')")
    simulate_p.set_defaults(func=cmd_simulate)

    campaign = sub.add_parser("campaign", help="sweep a scenario over many cases (batch simulation) into a table")
    campaign.add_argument("spec", metavar="SPEC.yaml", help="campaign file (see companion.campaign.spec)")
    campaign.add_argument("--out", metavar="DIR",
                          help="results folder (default: campaign-<spec name>); rerun to resume")
    campaign.add_argument("--workers", type=_positive(int), default=1, metavar="N", help="worker processes (default 1)")
    campaign.add_argument("--engine", choices=["local", "dask", "ray"], default="local",
                          help="local (no server, default) or dask (a local cluster, or --scheduler)")
    campaign.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler to run on, e.g. tcp://10.0.0.5:8786")
    campaign.add_argument("--json", action="store_true", help="print cases, wall_s, cases_per_s and the results path")
    campaign.add_argument("--case", type=int, metavar="N", help="with --scenario-out: write case N as a scenario")
    campaign.add_argument("--scenario-out", metavar="FILE", help="scenario file for --case N (companion simulate FILE)")
    campaign.add_argument("--no-plots", action="store_true", help="skip the plots (OUT/plots/*.png)")
    campaign.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                          help="progress bar on stderr (default: when stderr is a terminal)")
    campaign.set_defaults(func=cmd_campaign)

    run = sub.add_parser("run", help="run the service beside an autopilot")
    run.add_argument("--config", metavar="CONFIG.yaml", help="deployment settings (see companion.config)")
    run.add_argument("--scenario", metavar="SCENARIO", help="scenario name or path (overrides the config)")
    run.add_argument("--connect", metavar="URL", help="link URL, e.g. udpin://0.0.0.0:14540 (overrides the config)")
    run.add_argument("--output", choices=OUTPUT_NAMES, metavar="NAME",
                     help=f"what the autopilot is sent (overrides the config key output; default {DEFAULT_OUTPUT}): "
                          f"{outputs_help()}")
    run.add_argument("--tlog", metavar="PATH", help="record every packet in and out to this .tlog")
    run.add_argument("--checkpoint", metavar="PATH", help="theta_hat checkpoint file (overrides the config)")
    run.add_argument("--signing-key", metavar="PATH",
                     help="MAVLink 2 signing key file: 32 bytes or a passphrase (sha256, as MAVProxy); "
                          "mode 600; unsigned packets refused unless the config says require: false")
    run.add_argument("--no-reconnect", action="store_true",
                     help="exit with code 1 when a tcp/serial link is lost (default: re-open it, back-off up to 1 s)")
    run.add_argument("--max-steps", type=_positive(int), metavar="N", help="stop after answering N samples")
    run.add_argument("--duration", type=_positive(float), metavar="S", help="stop after S seconds")
    run.add_argument("--trajectory", metavar="OUT.csv", help="write t, x_i, xr_i, u_i per step at exit")
    run.add_argument("--plot", metavar="OUT.png", help="plot the run at exit")
    run.add_argument("--summary-json", metavar="OUT.json", help="write the run's metrics at exit")
    run.set_defaults(func=cmd_run)

    replay = sub.add_parser("replay", help="feed a .tlog or a DDS record (px4-dds) through the controller; exit 1 "
                                           "on any mismatch")
    replay.add_argument("log", metavar="LOG", help="a .tlog (the outputs on MAVLink) or a DDS record file (px4-dds)")
    replay.add_argument("--config", metavar="CONFIG.yaml")
    replay.add_argument("--scenario", metavar="SCENARIO",
                        help="scenario to replay with (default: the one the log names, else the config's)")
    replay.add_argument("--output", choices=OUTPUT_NAMES, metavar="NAME",
                        help="output to recompute when the log does not name one (a log the companion wrote "
                             "names its output at the start)")
    replay.add_argument("--tlog", metavar="RUN.tlog",
                        help="with a DDS record: the same run's .tlog, for the setpoints that came over MAVLink")
    replay.add_argument("--json", action="store_true", help="print the report as JSON")
    replay.set_defaults(func=cmd_replay)

    demo = sub.add_parser("demo", help="fly a scenario: SITL stub + companion on loopback")
    demo.add_argument("--autopilot", choices=("px4-1.13", "px4", "ardupilot"), default="px4-1.13",
                      help="px4-1.13 (default): the #139 stub in lockstep; px4: the stub's PX4 1.16 personality "
                           "over DDS, three runs (adapted: the companion flies it, px4: PX4's own controllers, "
                           "oracle); ardupilot: the stub's ArduPilot personality running the Lua bridge, three "
                           "runs (adapted, nominal, oracle)")
    demo.add_argument("--scenario", metavar="SCENARIO",
                      help="default: paper (px4-1.13), px4_hover_fault (px4), ardupilot_hex_fault (ardupilot)")
    demo.add_argument("--speedup", type=_positive(float), default=4.0, metavar="X",
                      help="px4, ardupilot: simulated seconds per wall second of the personality (default 4; px4: "
                           "at most, its adapted run in lockstep)")
    demo.add_argument("--json", action="store_true", help="print the summary as JSON")
    demo.add_argument("--trajectory", metavar="OUT.csv", help="t, x_i, xr_i, u_i per step")
    demo.add_argument("--plot", metavar="OUT.png", help="default: companion-demo/demo.png")
    demo.add_argument("--tlog", metavar="OUT.tlog",
                      help="default: companion-demo/demo.tlog (ardupilot: companion-demo/ardupilot.tlog for the "
                           "adapted run, beside it -nominal and -oracle)")
    demo.add_argument("--record", metavar="OUT.ddsrec",
                      help="px4: the companion's DDS record of the adapted run (default companion-demo/px4.ddsrec), "
                           "beside it the personality's of -px4 and -oracle")
    demo.set_defaults(func=cmd_demo)

    add_bridge_parser(sub)
    bench = sub.add_parser("bench", help="speed figures: allocator step, loop latency against peers, simulation")
    bench.add_argument("--quick", action="store_true", help="short runs (under 2 minutes in all), same keys")
    bench.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON (times in us)")
    bench.set_defaults(func=cmd_bench)

    identify_p = sub.add_parser("identify", help="which motor is weak? per-motor effectiveness from a flight log")
    identify_p.add_argument("log", metavar="LOG", help="PX4 .ulg, ArduPilot DataFlash .bin, MAVLink .tlog, or "
                                                       ".csv/.csv.gz with --map")
    identify_p.add_argument("--baseline", metavar="HEALTHY_LOG",
                            help="a healthy flight of the same airframe: effectiveness relative to it (1.0 = as "
                                 "healthy), its trim asymmetry cancelled; default: against the nominal model")
    identify_p.add_argument("--frame", default="quad_x", metavar="FRAME",
                            help="frame name or path, motors in the log's output order (default quad_x)")
    identify_p.add_argument("--map", metavar="MAP.yaml", help="column map of a CSV log (docs/identify.md)")
    identify_p.add_argument("--json", action="store_true",
                            help="print effectiveness, uncertainty, weakest_motor (1-based or null), samples_used")
    identify_p.add_argument("--plot", metavar="FILE.png", help="plot the estimate over time beside rates and outputs")
    identify_p.set_defaults(func=cmd_identify)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level or "WARNING", json_lines=args.log_json)
    try:
        if getattr(args, "plot", None):
            require_plotting("--plot")  # before any work, not after a run
        return args.func(args)
    except (ConfigError, DesignError, LinkConfigError, TlogPathError, OSError, PlottingUnavailableError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
