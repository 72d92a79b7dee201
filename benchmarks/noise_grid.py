"""The product against PX4's rate controller and INDI under real-vehicle noise: the grid of issue 14.

For every case (scenario x motor x seed x noise) the same run is flown by the product's default controller
(through the live chain) and by the baselines of :mod:`companion.baselines` (same plant, same noise draws),
and each is measured on the true body rates against the same desired response. Prints one line per case as
JSON (``--jsonl OUT``) and, at the end, the table of ratios docs/noise.md shows::

    python benchmarks/noise_grid.py [--scenarios hover_motor_fault,hover_motor_fault_hex_x,...]
        [--motors 1,2,...] [--seeds 1-10] [--noise 0,0.5,1,2,outdoor_hover] [--workers 2] [--jsonl OUT]
    python benchmarks/noise_grid.py --summarise OUT      # the table of an earlier run

``--noise`` takes white gyro noise levels in deg/s or the name of an environment profile. The fault is the
scenario's own (its first fault's time and effectiveness) moved to ``--motors``; ``--no-fault`` flies the
cases without it, ``--cg-offset-m 0.01`` adds a centre-of-gravity offset along x (the pure moment disturbance).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

from companion.baselines import best_px4, compare, noise_case, ratio
from mixers.scenario import load_scenario

BASELINE_NAMES = ("px4_rate", "px4_rate_matched", "indi", "oracle")


def fly_case(case: dict) -> dict:
    scenario = noise_case(case["scenario"], motor=case["motor"], seed=case["seed"], noise=case["noise"],
                          fault=case["fault"], cg_offset_m=case["cg_offset_m"])
    return {**case, **compare(scenario, BASELINE_NAMES)}


def parse_range(text: str) -> list[int]:
    if "-" in text:
        low, high = text.split("-")
        return list(range(int(low), int(high) + 1))
    return [int(v) for v in text.split(",")]


def summary(results: list[dict]) -> list[str]:
    """Markdown rows: per scenario and noise, median and worst ratios of the product to each baseline."""
    rows = ["| scenario | noise | cases | diverged | tilt / px4 (median, max) | RMS / px4 (median, max) | "
            "tilt / indi (median, max) | RMS / indi (median, max) | product tilt deg (median) |",
            "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for result in results:
        groups.setdefault((result["scenario"], result["noise"]), []).append(result)
    for (scenario, noise), group in sorted(groups.items()):
        cells = []
        for key, baseline in (("max_tilt_after_fault_deg", "px4"), ("rms_after_fault_rad_s", "px4"),
                              ("max_tilt_after_fault_deg", "indi"), ("rms_after_fault_rad_s", "indi")):
            values = []
            for r in group:
                base = best_px4(r["baselines"], key) if baseline == "px4" else r["baselines"]["indi"]
                value = ratio(r["product"], base, key)
                if value is not None:
                    values.append(value)
            cells.append(f"{statistics.median(values):.3f}, {max(values):.3f}" if values else "n/a")
        diverged = sum(r["product"]["diverged"] for r in group)
        tilts = [r["product"].get("max_tilt_after_fault_deg") for r in group]
        tilt_text = f"{statistics.median([t for t in tilts if isinstance(t, float)]):.2f}" if any(
            isinstance(t, float) for t in tilts) else "n/a"
        rows.append(f"| {scenario} | {noise} | {len(group)} | {diverged} | " + " | ".join(cells) + f" | {tilt_text} |")
    return rows


def run_cases(fly: Callable[[dict], dict], cases: list[dict], *, workers: int, jsonl: Path | None) -> list[dict]:
    """``fly`` every case in ``workers`` processes, in order; each result also a JSON line of ``jsonl`` as it comes."""
    results = []
    out = jsonl.open("w", encoding="utf-8") if jsonl else None
    try:
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
            for result in pool.map(fly, cases):
                results.append(result)
                if out is not None:
                    out.write(json.dumps(result) + "\n")
                    out.flush()
    finally:
        if out is not None:
            out.close()
    return results


def read_jsonl(path: Path) -> list[dict]:
    """The results of an earlier ``--jsonl``."""
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def grid_parser(description: str, *, scenarios: str, noise: str) -> argparse.ArgumentParser:
    """The options every grid takes: which cases (``--scenarios``, ``--motors``, ``--seeds``, ``--noise``, without
    the fault ``--no-fault``, a centre-of-gravity offset along x ``--cg-offset-m``), how (``--workers``,
    ``--jsonl``) or only the table of an earlier run (``--summarise``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--scenarios", default=scenarios)
    parser.add_argument("--motors", default="1-6")
    parser.add_argument("--seeds", default="1-10")
    parser.add_argument("--noise", default=noise)
    parser.add_argument("--no-fault", action="store_true")
    parser.add_argument("--cg-offset-m", type=float, default=0.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--jsonl", type=Path)
    parser.add_argument("--summarise", type=Path, metavar="JSONL",
                        help="print the table of an earlier --jsonl; fly nothing")
    return parser


def run_grid(args: argparse.Namespace, fly: Callable[[dict], dict], table: Callable[[list[dict]], list[str]]) -> int:
    """Print ``table`` of ``--summarise``'s results, or of every case the options name flown by ``fly``."""
    if args.summarise is not None:
        print("\n".join(table(read_jsonl(args.summarise))))
        return 0
    cases = [{"scenario": s, "motor": m, "seed": seed, "noise": n, "fault": not args.no_fault,
              "cg_offset_m": args.cg_offset_m}
             for s in args.scenarios.split(",") for n in args.noise.split(",")
             for m in parse_range(args.motors) if m <= load_scenario(s).frame.motor_count
             for seed in parse_range(args.seeds)]
    print("\n".join(table(run_cases(fly, cases, workers=args.workers, jsonl=args.jsonl))))
    return 0


def main(argv: list[str]) -> int:
    parser = grid_parser(__doc__.splitlines()[0], scenarios="hover_motor_fault,hover_motor_fault_hex_x",
                         noise="0,0.5,1,2,outdoor_hover")
    return run_grid(parser.parse_args(argv), fly_case, summary)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
