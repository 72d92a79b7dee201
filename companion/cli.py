"""The ``companion`` command line: design, simulate (and the service commands).

Exit status: 0 on success, 2 for bad input (the message names the key and the
value), 1 when a check fails (e.g. a replay mismatch).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from importlib import metadata

import numpy as np

from mixers.errors import ConfigError, DesignError
from mixers.fields import load_yaml_mapping
from mixers.geometry import effectiveness_matrix, load_frame
from mixers.scenario import Scenario, load_scenario, resolve_scenario_path
from mixers.design import make_design
from mixers.references import ConstantReference, sample

from .simulation import plot_trajectory, simulate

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="logging level (default WARNING)")
    sub = parser.add_subparsers(dest="command", required=True)

    design = sub.add_parser("design", help="print M, A_r, B_r, K1, K2, P, m* and the eta0 bound")
    design.add_argument("target", metavar="FRAME_OR_SCENARIO", help="frame name/path or scenario name/path")
    design.add_argument("--json", action="store_true", help="print JSON (matrices as lists of rows, SI units)")
    design.add_argument("--rate-hz", type=float, default=PAPER_RATE_HZ,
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (ConfigError, DesignError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
