"""Speed of :class:`mixers.plants.rigid_body.RigidBodyPlant` (a script, not a test).

Steps the plant at a 250 Hz control rate with a 1 kHz physics rate (4 RK4 substeps per
step), random commands about hover and gyro noise on, and prints simulated seconds per
wall-clock second and microseconds per substep. The marginal cost of one substep (the RK4
loop alone) comes from a second run at 4 kHz, where only the substep count changes::

    python benchmarks/bench_rigid_body.py [--frame hex_x] [--duration 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mixers.geometry import load_frame
from mixers.plants.rigid_body import RigidBodyPlant

CONTROL_RATE_HZ = 250.0
PHYSICS_RATE_HZ = 1000.0


def run(frame_name: str, duration_s: float, physics_rate_hz: float) -> tuple[float, int, int]:
    """Wall time (s) of ``duration_s`` simulated seconds, the step count and substeps per step."""
    frame = load_frame(frame_name)
    plant = RigidBodyPlant(frame, control_period_s=1.0 / CONTROL_RATE_HZ, physics_rate_hz=physics_rate_hz,
                           gyro_noise_rad_s=0.002, seed=1)
    steps = round(duration_s * CONTROL_RATE_HZ)
    # Commands drawn up front: the benchmark times the plant, not the generator.
    rng = np.random.default_rng(0)
    commands = rng.normal(0.0, 0.05, (steps, frame.motor_count)) * plant.hover_speed_squared
    effectiveness = np.ones(frame.motor_count)
    start = time.perf_counter()
    for u in commands:
        plant.step(u, effectiveness)
        _ = plant.rates_rad_s  # a controller reads the gyro every step
    return time.perf_counter() - start, steps, plant.substeps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frame", default="hex_x")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    args = parser.parse_args()

    wall, steps, substeps = run(args.frame, args.duration, PHYSICS_RATE_HZ)
    fine_wall, _, fine_substeps = run(args.frame, args.duration, 4.0 * PHYSICS_RATE_HZ)
    marginal_us = (fine_wall - wall) / (steps * (fine_substeps - substeps)) * 1e6
    print(f"frame {args.frame}: {args.duration:g} s simulated at {CONTROL_RATE_HZ:g} Hz control, "
          f"{PHYSICS_RATE_HZ:g} Hz physics ({substeps} substeps per step)")
    print(f"  real-time factor      {args.duration / wall:8.1f} simulated s per wall s")
    print(f"  per control step      {wall / steps * 1e6:8.2f} us")
    print(f"  per substep (all-in)  {wall / (steps * substeps) * 1e6:8.2f} us")
    print(f"  per substep (RK4 only) {marginal_us:7.2f} us  (from a {4 * PHYSICS_RATE_HZ:g} Hz run)")


if __name__ == "__main__":
    main()
