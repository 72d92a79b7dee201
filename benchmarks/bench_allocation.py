"""Benchmark: cost of one controller step (adaptive vs pseudo-inverse) and offline simulation speed.

Run: python benchmarks/bench_allocation.py  (prints figures; asserts nothing)
"""

from __future__ import annotations

import dataclasses
import time
import tracemalloc

import numpy as np

from companion.simulation import simulate
from mixers.scenario import load_scenario


def time_per_call_us(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            function()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best * 1e6


def main() -> None:
    scenario = load_scenario("paper")
    design = scenario.design()
    x, r = np.full(3, 0.01), np.deg2rad(np.full(3, 5.0))
    variants = (("adaptive (eqs. 4, 9, 10)", True, "moments"), ("pseudo-inverse baseline", False, "moments"),
                ("adaptive, moments + thrust", True, "moments_and_thrust"))
    for label, adaptive, axes in variants:
        variant = dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, enabled=adaptive,
                                                                              eta0=None, eta0_override=False),
                                      allocation=dataclasses.replace(scenario.allocation, axes=axes))
        controller = variant.controller(design)
        controller.step(x, r)
        us = time_per_call_us(lambda: controller.step(x, r), 20_000)
        tracemalloc.start()
        for _ in range(1000):
            controller.step(x, r)
        current, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"controller step, {label:26s}: {us:6.2f} us/step  (traced peak over 1000 steps: {peak} B)")
    long = dataclasses.replace(scenario, duration_s=600.0)
    start = time.perf_counter()
    trajectory = simulate(long, design=design)
    elapsed = time.perf_counter() - start
    steps = len(trajectory.t_s)
    print(f"offline simulation (linear plant, adaptive): {steps / elapsed:,.0f} steps/s ({steps} steps in {elapsed:.3f} s)")


if __name__ == "__main__":
    main()
