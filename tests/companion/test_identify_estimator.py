"""Which steps of a log the identification replay learns from (companion/identify/estimator.py)."""

from pathlib import Path

import numpy as np

from companion.identify.estimator import EDGE_S, usable_steps
from companion.identify.log import FlightLog

RATE_HZ = 100.0


def _hover_log(commands: np.ndarray) -> FlightLog:
    n = commands.shape[0]
    return FlightLog(path=Path("flight.csv"), format="csv", t_s=np.arange(n) / RATE_HZ,
                     rates_rad_s=np.zeros((n, 3)), motors_norm=commands, motor_thrust="linear",
                     specific_force_z_m_s2=None, sources={})


def test_outputs_at_a_bound_are_used_and_outside_it_are_not():
    """An output at 0 or 1 is what the motor got (kept); one outside 0..1 is a request the mixer clipped,
    whose applied value the log does not hold (dropped)."""
    commands = np.full((400, 4), 0.5)
    at_bound, outside = [150, 151, 200], [250, 300]
    commands[150, 0], commands[151, 2], commands[200, 3] = 0.0, 1.0, 0.0
    commands[250, 1], commands[300, 0] = 1.2, -0.1
    steps = usable_steps(_hover_log(commands))
    assert steps[at_bound].all()
    assert not steps[outside].any()
    edges = round(EDGE_S * RATE_HZ)  # dropped at take-off and touch-down
    assert steps.sum() == (400 - 2 * edges) - len(outside)
