"""Campaign throughput against one ``companion simulate`` process per case, in one run.

    .venv/bin/python benchmarks/bench_campaign.py campaigns/linear_10k.yaml --workers 2 [--model rigid_body]

Runs the campaign (fresh output folder), then ``companion simulate`` on ``--sample`` of its
case files as separate processes (what a shell loop does), and prints cases per second for
both and the speed-up. The machine may be shared: compare the ratio, not the seconds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.campaign.runner import run_campaign
from companion.campaign.spec import load_campaign


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--engine", default="local")
    parser.add_argument("--model", help="override the base model (e.g. rigid_body)")
    parser.add_argument("--sample", type=int, default=6, help="cases timed through companion simulate")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        spec_path = Path(args.spec)
        if args.model:
            text = spec_path.read_text().replace("  model: linear", f"  model: {args.model}")
            spec_path = Path(folder) / spec_path.name
            spec_path.write_text(text)
        spec = load_campaign(spec_path)
        run = run_campaign(spec, Path(folder) / "out", engine=args.engine, workers=args.workers,
                           progress=sys.stderr)
        cases = np.random.default_rng(0).choice(spec.case_count, size=args.sample, replace=False)
        companion = Path(sys.executable).with_name("companion")
        started = time.perf_counter()
        for case in cases:
            scenario = Path(folder) / f"case{case}.yaml"
            scenario.write_text(spec.scenario_yaml(int(case)))
            subprocess.run([str(companion), "simulate", str(scenario), "--json"], check=True, capture_output=True)
        single_s = (time.perf_counter() - started) / len(cases)
    print(json.dumps({
        "spec": args.spec, "model": args.model or "as in spec", "engine": args.engine, "workers": args.workers,
        "cases": run.cases, "wall_s": round(run.wall_s, 2), "cases_per_s": round(run.cases_per_s, 1),
        "simulate_s_per_case": round(single_s, 3), "simulate_cases_per_s": round(1 / single_s, 2),
        "speedup_vs_simulate_per_case": round(run.cases_per_s * single_s, 1),
    }, indent=2))


if __name__ == "__main__":
    main()
