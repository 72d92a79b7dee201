"""The product against PX4's rate controller and INDI under real-vehicle noise: the grid of issue 14.

For every case (scenario x motor x seed x noise) the same run is flown by the product's default controller
(through the live chain) and by the baselines of :mod:`companion.baselines` (same plant, same noise draws),
and each is measured on the true body rates against the same desired response. Prints one line per case as
JSON (``--jsonl OUT``) and, at the end, the table of ratios docs/noise.md shows::

    python benchmarks/noise_grid.py [--scenarios hover_motor_fault,hover_motor_fault_hex_x,...]
        [--motors 1,2,...] [--seeds 1-10] [--noise 0,0.5,1,2,outdoor_hover] [--workers 2] [--jsonl OUT]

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
from pathlib import Path

from companion.baselines import first_fault_s, fly_baselines, ratio, true_rate_metrics
from companion.simulation import simulate
from mixers.fields import load_yaml_mapping
from mixers.scenario import resolve_scenario_path, scenario_from_mapping

BASELINE_NAMES = ("px4_rate", "px4_rate_matched", "indi", "oracle")


def case_scenario(name: str, *, motor: int, seed: int, noise: str, fault: bool, cg_offset_m: float):
    path = resolve_scenario_path(name)
    mapping = load_yaml_mapping(path, "scenario")
    faults = mapping.get("faults", [])
    if fault and faults:
        mapping["faults"] = [{**faults[0], "motor": motor}]
    elif not fault:
        mapping["faults"] = []
    simulation = {**mapping.get("simulation", {}), "seed": seed}
    try:
        simulation["gyro_noise_deg_s"] = float(noise)
    except ValueError:
        simulation["environment"] = noise
    if cg_offset_m:
        simulation["cg_offset_m"] = [cg_offset_m, 0.0, 0.0]
    mapping["simulation"] = simulation
    return scenario_from_mapping(mapping, name=name, base_dir=path.parent)


def fly_case(case: dict) -> dict:
    scenario = case_scenario(case["scenario"], motor=case["motor"], seed=case["seed"], noise=case["noise"],
                             fault=case["fault"], cg_offset_m=case["cg_offset_m"])
    trajectory = simulate(scenario)
    product = true_rate_metrics(trajectory, first_fault_s(scenario))
    baselines = fly_baselines(scenario, BASELINE_NAMES)
    return {**case, "product": product, "baselines": baselines}


def _range(text: str) -> list[int]:
    if "-" in text:
        low, high = text.split("-")
        return list(range(int(low), int(high) + 1))
    return [int(v) for v in text.split(",")]


def best_px4(result: dict, key: str) -> dict:
    """The better of PX4's stock and bandwidth-matched gains on ``key`` (a diverged run counts as worse)."""
    runs = [result["baselines"][name] for name in ("px4_rate", "px4_rate_matched")]
    flown = [run for run in runs if not run["diverged"] and isinstance(run.get(key), float)]
    return min(flown, key=lambda run: run[key]) if flown else runs[0]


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
                base = best_px4(r, key) if baseline == "px4" else r["baselines"]["indi"]
                value = ratio(r["product"], base, key)
                if value is not None:
                    values.append(value)
            cells.append(f"{statistics.median(values):.2f}, {max(values):.2f}" if values else "n/a")
        diverged = sum(r["product"]["diverged"] for r in group)
        tilts = [r["product"].get("max_tilt_after_fault_deg") for r in group]
        tilt_text = f"{statistics.median([t for t in tilts if isinstance(t, float)]):.2f}" if any(
            isinstance(t, float) for t in tilts) else "n/a"
        rows.append(f"| {scenario} | {noise} | {len(group)} | {diverged} | " + " | ".join(cells) + f" | {tilt_text} |")
    return rows


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="hover_motor_fault,hover_motor_fault_hex_x")
    parser.add_argument("--motors", default="1-6")
    parser.add_argument("--seeds", default="1-10")
    parser.add_argument("--noise", default="0,0.5,1,2,outdoor_hover")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-fault", action="store_true")
    parser.add_argument("--cg-offset-m", type=float, default=0.0)
    parser.add_argument("--jsonl", type=Path)
    args = parser.parse_args(argv)
    cases = [{"scenario": s, "motor": m, "seed": seed, "noise": n, "fault": not args.no_fault,
              "cg_offset_m": args.cg_offset_m}
             for s in args.scenarios.split(",") for n in args.noise.split(",")
             for m in _range(args.motors) for seed in _range(args.seeds)]
    results = []
    out = args.jsonl.open("w", encoding="utf-8") if args.jsonl else None
    try:
        with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
            for result in pool.map(fly_case, cases):
                results.append(result)
                line = json.dumps(result)
                if out is not None:
                    out.write(line + "\n")
                    out.flush()
    finally:
        if out is not None:
            out.close()
    print("\n".join(summary(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
