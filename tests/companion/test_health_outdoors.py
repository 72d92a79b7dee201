"""Issue 22's EFF_i must-show: in hover with the ``outdoor_hover`` profile, the lowest ``EFF_i`` names the failed
motor within 0.05 of its true effectiveness.

``EFF_i`` is what ``companion simulate --json`` reports (``effectiveness_estimate``): the health estimate of
:mod:`mixers.health` (the thrust and moment balances fitted over the last 10 s) replayed over the run, the
same arithmetic the live loop steps per sample. Seed 1: the paper's hexacopter on every motor, hex X on
motors 2 and 6, the quadrotor on motor 1; the two cases the estimators before it read worst, and the one
case of 160 it misses. ``docs/noise.md`` has seeds 1-10 on every motor of the three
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
    *((("hover_motor_fault", m, 1, e) for m, e in zip(range(1, 7), (0.014, 0.013, 0.014, 0.015, 0.017, 0.015),
                                                        strict=True))),
    ("hover_motor_fault_hex_x", 2, 1, 0.005),
    ("hover_motor_fault_hex_x", 6, 1, 0.007),
    ("hover_motor_fault_quad_x", 1, 1, 0.003),
    ("hover_motor_fault", 3, 3, 0.017),  # the theta_hat learner beside the law read 0.062 here
    ("hover_motor_fault_quad_x", 3, 9, 0.004),  # 5 s exponential means of the thrust fit read 0.049 here
])
def test_outdoors_the_lowest_eff_names_the_failed_motor_within_0_05(name: str, motor: int, seed: int,
                                                                    measured: float) -> None:
    estimate, truth = outdoor_estimate(name, motor, seed)
    assert int(np.argmin(estimate)) == motor - 1, estimate
    error = float(np.max(np.abs(estimate - truth)))
    assert error <= 0.05, estimate
    assert error == pytest.approx(measured, abs=0.002)  # the figure docs/noise.md prints for this case


@pytest.mark.xfail(strict=True, reason="measured 0.058 (0.592 for 0.65, motors 2 and 5 at 1.057): the one case of 160 "
                                       "outside 0.05 (benchmarks/health_grid.py). The window's moment balance "
                                       "(which keeps real flights with a wrong thrust model from blaming one "
                                       "motor) is the difference: the thrust balance alone read it 0.002 off, "
                                       "with the balance at a tenth of its weight 0.010 (docs/noise.md)")
def test_outdoors_within_0_05_on_the_worst_case() -> None:
    estimate, truth = outdoor_estimate("hover_motor_fault", 1, seed=7)
    assert int(np.argmin(estimate)) == 0  # named: in all 160 cases
    assert float(np.max(np.abs(estimate - truth))) <= 0.05


def test_the_live_loop_reports_what_the_offline_replay_does() -> None:
    """The loop's output steps the health estimate per sample (px4-actuator-control); ``simulate --json`` replays
    the trajectory. Same samples, same commands, same zacc: the same EFF_i."""
    scenario = noise_case("hover_motor_fault", motor=4, seed=2, noise="outdoor_hover")
    loop, controller = offline_loop(scenario)
    trajectory = simulate(scenario, loop=(loop, controller))
    replayed = np.array(run_summary(trajectory, scenario, controller)["effectiveness_estimate"])
    assert int(np.argmin(replayed)) == 3
    np.testing.assert_allclose(loop.output.effectiveness_estimate(), replayed, rtol=0, atol=1e-9)
