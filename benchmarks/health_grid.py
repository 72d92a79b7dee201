"""EFF_i outdoors, the must-show of issue 22: every hover case of ``outdoor_hover``, scenario x motor x seed.

Each case is a shipped hover scenario with its fault moved to the motor, flown by its default controller
through the live chain (:func:`companion.baselines.noise_case`, :func:`companion.simulation.simulate`); its
``EFF_i`` is what ``companion simulate --json`` reports (the health learner of :mod:`mixers.health`). Prints
one JSON line per case (``--jsonl OUT``) and, at the end, the table docs/noise.md shows::

    python benchmarks/health_grid.py [--scenarios hover_motor_fault,hover_motor_fault_hex_x,hover_motor_fault_quad_x]
        [--motors 1-6] [--seeds 1-10] [--noise outdoor_hover] [--cg-offset-m 0] [--no-fault] [--workers 2]
        [--jsonl OUT]
    python benchmarks/health_grid.py --summarise OUT      # the table of an earlier run

``--cg-offset-m D`` moves the centre of gravity forward by D (a healthy vehicle should still read healthy;
docs/thrust_allocation.md); ``--no-fault`` flies without the fault (give ``--motors 1``: the motor is then
only a label), and the error is then how far the healthy vehicle reads from 1.
"""

from __future__ import annotations

import statistics
import sys

import numpy as np
from noise_grid import grid_parser, run_grid

from companion.baselines import noise_case
from companion.simulation import simulate
from companion.trajectory import run_summary

#: The issue's bound on |EFF_i - truth|.
BOUND = 0.05


def fly_case(case: dict) -> dict:
    scenario = noise_case(case["scenario"], motor=case["motor"], seed=case["seed"], noise=case["noise"],
                          fault=case["fault"], cg_offset_m=case["cg_offset_m"])
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller)
    estimate = np.array(run_summary(trajectory, scenario, controller)["effectiveness_estimate"])
    truth = trajectory.effectiveness[-1]
    named = int(np.argmin(estimate)) + 1 == case["motor"] if case["fault"] else None
    return {**case, "estimate": estimate.tolist(), "truth": truth.tolist(),
            "error": float(np.max(np.abs(estimate - truth))), "named": named}


def summary(results: list[dict]) -> list[str]:
    """Markdown rows: per scenario, noise, CG offset and fault, cases named, within the bound, the error and the
    estimates (without a fault every motor is a healthy one)."""
    rows = [f"| scenario | noise | CG offset m | fault | cases | named | within {BOUND} | max error (median) | "
            "failed motor reads | healthy motors read | cases above the bound (seed, motor, error) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str, float, bool], list[dict]] = {}
    for result in results:  # lines of runs before the CG and fault options: a fault, the CG at the centre
        key = (result["scenario"], result["noise"], result.get("cg_offset_m", 0.0), result.get("fault", True))
        groups.setdefault(key, []).append(result)
    for (scenario, noise, offset_m, fault), group in sorted(groups.items()):
        errors = [r["error"] for r in group]
        failed = [r["estimate"][r["motor"] - 1] for r in group] if fault else []
        healthy = [v for r in group for i, v in enumerate(r["estimate"]) if not (fault and i == r["motor"] - 1)]
        above = ", ".join(f"({r['seed']}, {r['motor']}, {r['error']:.3f})" for r in group if r["error"] > BOUND)
        named = str(sum(bool(r["named"]) for r in group)) if fault else "-"
        reads = f"{min(failed):.3f}-{max(failed):.3f}" if failed else "-"
        rows.append(f"| {scenario} | {noise} | {offset_m:g} | {'yes' if fault else 'no'} | {len(group)} | {named} | "
                    f"{sum(e <= BOUND for e in errors)} | {max(errors):.3f} ({statistics.median(errors):.3f}) | "
                    f"{reads} | {min(healthy):.3f}-{max(healthy):.3f} | {above or '-'} |")
    return rows


def main(argv: list[str]) -> int:
    parser = grid_parser(__doc__.splitlines()[0], noise="outdoor_hover",
                         scenarios="hover_motor_fault,hover_motor_fault_hex_x,hover_motor_fault_quad_x")
    return run_grid(parser.parse_args(argv), fly_case, summary)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
