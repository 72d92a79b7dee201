"""The live ``EFF_i`` estimate (mixers.health) on real flights: CrazyPAD's Crazyflie 2.1 with a cut motor-3 propeller.

Each log is replayed sample by sample through :class:`mixers.health.HealthEstimator` as the live loop steps it
(rates, the commanded squared speeds, the accelerometer's ``f_z``; a step ``companion identify`` would not
learn from is given as not learnt), with the frame file's thrust model, which reads this vehicle's thrust
1.47 times too high (measured / model 0.68 in hover). The estimate's level is therefore not the truth, but the
moment balance keeps the shortfall spread instead of blaming one motor: every cut flight names motor 3, and
motor 3 against the healthy flight (the mean over the second half of each flight, evaluated every second)
agrees with ``companion identify``'s replay (``tests/companion/test_identify_crazypad.py``).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from companion.identify import read_log
from companion.identify.estimator import commanded_speed_squared, usable_steps
from mixers.design import make_design
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, load_frame
from mixers.health import HealthEstimator
from mixers.virtual_inputs import thrust_inputs

pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parents[1] / "data" / "crazypad"
MAP = DATA / "crazypad.map.yaml"
CUTS = {1.5: "cut_propeller_M3_1.5mm_1.5mm_44mm", 2.5: "cut_propeller_M3_2.5mm_2.5mm_42mm",
        4.0: "cut_propeller_M3_4mm_4mm_39mm"}
#: companion identify's motor 3 against log 00, per flight (test_identify_crazypad.MEASURED_M3).
IDENTIFY_M3 = {1.5: [0.925, 0.914, 0.944], 2.5: [0.827, 0.835, 0.833], 4.0: [0.763, 0.778, 0.776]}


@functools.cache
def replayed(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(EFF_i at the end, the mean of its once-a-second values over the second half) of one log."""
    frame = load_frame("crazyflie21")
    log = read_log(DATA / f"{name}.csv.gz", motor_count=frame.motor_count, map_path=MAP)
    design = make_design(M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2, period_s=1.0 / log.rate_hz,
                         continuous_A=-20.0 * np.eye(3), R=np.eye(3), r_star=1.0)
    weight_N = frame.mass_kg * GRAVITY_M_S2
    health = HealthEstimator(thrust_inputs(design, frame, thrust_N=weight_N, thrust_star_N=2.0 * weight_N), frame,
                             log.rate_hz)
    commands = commanded_speed_squared(log, frame)
    learnt = usable_steps(log)
    every = round(log.rate_hz)
    values = []
    for k in range(learnt.size):
        if np.all(np.isfinite(commands[k])):
            health.step(log.rates_rad_s[k], log.rates_rad_s[k + 1], commands[k], log.specific_force_z_m_s2[k],
                        learn=bool(learnt[k]))
            if learnt[k] and k % every == 0:
                values.append(health.estimate())
    history = np.array(values)
    return history[-1], history[len(history) // 2:].mean(axis=0)


@pytest.mark.parametrize("log", [0, 1, 2])
@pytest.mark.parametrize("cut_mm", sorted(CUTS))
def test_every_cut_flight_names_motor_3_as_identify_reads_it(cut_mm: float, log: int) -> None:
    end, mean = replayed(f"{CUTS[cut_mm]}__E8_log{log:02d}")
    assert int(np.argmin(end)) == 2, end
    _, healthy = replayed("normal_flight__E8_log00")
    # Measured 0.906-0.928, 0.852-0.875, 0.770-0.804 (identify: 0.914-0.944, 0.827-0.835, 0.763-0.778).
    assert abs(mean[2] / healthy[2] - IDENTIFY_M3[cut_mm][log]) < 0.05


@pytest.mark.parametrize("log", [1, 2])
def test_healthy_flights_read_as_the_first(log: int) -> None:
    _, mean = replayed(f"normal_flight__E8_log{log:02d}")
    _, first = replayed("normal_flight__E8_log00")
    assert np.max(np.abs(mean / first - 1.0)) < 0.04  # measured 0.992-1.026
