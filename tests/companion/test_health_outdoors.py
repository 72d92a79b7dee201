"""Issue 22's EFF_i must-show: in hover with the ``outdoor_hover`` profile, the lowest ``EFF_i`` names the failed
motor within 0.05 of its true effectiveness.

``EFF_i`` is what ``companion simulate --json`` reports (``effectiveness_estimate``): the health estimate of
:mod:`mixers.health` (the thrust and moment balances fitted over the last 10 s) replayed over the run, the
same arithmetic the live loop steps per sample. Seed 1: the paper's hexacopter on every motor, hex X on
motors 2 and 6, the quadrotor on motor 1; the cases the estimators before it read worst (the last the one of 160
outside 0.05 before the fit took the centre of gravity's offset); a healthy vehicle with its centre of gravity
off the rotors' centre. ``docs/noise.md`` has seeds 1-10 on every motor of the three
(``benchmarks/health_grid.py``). The control law's theta_hat, which EFF_i was read off before, was
0.02-0.15 off here.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.baselines import noise_case
from companion.simulation import offline_loop, simulate
from companion.trajectory import run_summary

pytestmark = pytest.mark.slow


def outdoor_estimate(name: str, motor: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(EFF_i, true effectiveness at the end) of hover ``name`` outdoors, the fault on ``motor``."""
    scenario = noise_case(name, motor=motor, seed=seed, noise="outdoor_hover")
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller)
    estimate = np.array(run_summary(trajectory, scenario, controller)["effectiveness_estimate"])
    return estimate, trajectory.effectiveness[-1]


@pytest.mark.parametrize(("name", "motor", "seed", "measured"), [
    *((("hover_motor_fault", m, 1, e) for m, e in zip(range(1, 7), (0.009, 0.013, 0.007, 0.008, 0.017, 0.017),
                                                        strict=True))),
    ("hover_motor_fault_hex_x", 2, 1, 0.002),
    ("hover_motor_fault_hex_x", 6, 1, 0.002),
    ("hover_motor_fault_quad_x", 1, 1, 0.001),
    ("hover_motor_fault", 3, 3, 0.009),  # the theta_hat learner beside the law read 0.062 here
    ("hover_motor_fault_quad_x", 3, 9, 0.003),  # 5 s exponential means of the thrust fit read 0.049 here
    ("hover_motor_fault", 1, 7, 0.003),  # without the fit's CG offset 0.058 (0.592 for 0.65), the worst of 160
])
def test_outdoors_the_lowest_eff_names_the_failed_motor_within_0_05(name: str, motor: int, seed: int,
                                                                    measured: float) -> None:
    estimate, truth = outdoor_estimate(name, motor, seed)
    assert int(np.argmin(estimate)) == motor - 1, estimate
    error = float(np.max(np.abs(estimate - truth)))
    assert error <= 0.05, estimate
    assert error == pytest.approx(measured, abs=0.002)  # the figure docs/noise.md prints for this case


@pytest.mark.parametrize(("name", "offset_m", "measured"), [
    ("hover_motor_fault_hex_x", 0.005, 0.001),  # without the fit's CG offset 0.073 (motor 1 at 0.927)
    ("hover_motor_fault_quad_x", 0.02, 0.001),  # without it 0.127 (0.898, 1.125, 1.127, 0.901)
])
def test_outdoors_a_healthy_vehicle_with_its_cg_off_centre_reads_healthy(name: str, offset_m: float,
                                                                          measured: float) -> None:
    scenario = noise_case(name, seed=1, noise="outdoor_hover", fault=False, cg_offset_m=offset_m)
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller)
    estimate = np.array(run_summary(trajectory, scenario, controller)["effectiveness_estimate"])
    assert float(np.max(np.abs(estimate - 1.0))) == pytest.approx(measured, abs=0.002), estimate


def test_the_live_loop_reports_what_the_offline_replay_does() -> None:
    """The loop's output steps the health estimate per sample (px4-actuator-control); ``simulate --json`` replays
    the trajectory. Same samples, same commands, same zacc: the same EFF_i."""
    scenario = noise_case("hover_motor_fault", motor=4, seed=2, noise="outdoor_hover")
    loop, controller = offline_loop(scenario)
    trajectory = simulate(scenario, loop=(loop, controller))
    replayed = np.array(run_summary(trajectory, scenario, controller)["effectiveness_estimate"])
    assert int(np.argmin(replayed)) == 3
    np.testing.assert_allclose(loop.output.effectiveness_estimate(), replayed, rtol=0, atol=1e-9)
