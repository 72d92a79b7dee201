"""The ``outdoor_hover`` environment against real flight logs (docs/environment.md, "Calibration").

A fault-free hover of each shipped hexacopter scenario, flown by PX4's rate controller (feedback ``px4_rate`` with
its ``px4`` allocator) with the profile on, analysed with the real-log method (:func:`mixers.spectra.gyro_figures`),
must show what healthy vehicles from 30 g to 3 kg show at the rate-controller input
(/work/shared/real_flight_data.md section 3): 2-4 deg/s RMS on roll and pitch above 2 Hz after the 20 Hz low-pass,
0.3-1 deg/s of it in 10-20 Hz, 0.4-0.8 deg/s on yaw; and, motors stopped, the sensor floor of 0.03-0.25 deg/s.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.simulation import simulate
from mixers.fields import load_yaml_mapping
from mixers.plants import RigidBodyPlant
from mixers.scenario import Scenario, resolve_scenario_path, scenario_from_mapping
from mixers.spectra import gyro_figures

FRAMES = ["hover_motor_fault", "hover_motor_fault_hex_x"]  # paper_hexacopter 100 Hz, hex_x 400 Hz
LAW = "px4_rate"
DURATION_S = 30.0
SETTLE_S = 2.0  # left out: the integrators take up the hover trim's rounding, the filters start

#: Healthy vehicles' figures at the rate-controller input (real_flight_data.md section 3), deg/s [low, high].
LOG_FLIGHT_ROLL_PITCH, LOG_BAND_ROLL_PITCH, LOG_FLIGHT_YAW, LOG_REST = (2.0, 4.0), (0.3, 1.0), (0.4, 0.8), (0.03, 0.25)
#: Measured with seed 1: flight roll, pitch, yaw and 10-20 Hz roll, pitch (deg/s); over seeds 1-6 each spreads by at
#: most +-7 %. Held within a factor REGRESSION of them, so a 2x change fails even where the logs' range would pass.
MEASURED = {
    "hover_motor_fault": ([3.04, 3.29, 0.605], [0.474, 0.528]),
    "hover_motor_fault_hex_x": ([2.83, 2.90, 0.594], [0.541, 0.529]),
}
REGRESSION = 1.4


def calibration_scenario(name: str, *, seed: int = 1, **simulation: object) -> Scenario:
    """The shipped hover ``name`` without its fault, flown by PX4's rate controller and allocator (moments and
    thrust), under ``outdoor_hover`` (``simulation`` overrides keys)."""
    mapping = load_yaml_mapping(resolve_scenario_path(name), "scenario")
    mapping.pop("faults", None)
    mapping["duration_s"] = DURATION_S
    mapping["allocation"] = {"axes": "moments_and_thrust"}  # the law's own allocator: px4
    mapping["controller"] = {"feedback": LAW}
    mapping["simulation"] = {**mapping.get("simulation", {}), "environment": "outdoor_hover", "seed": seed,
                             **simulation}
    scenario = scenario_from_mapping(mapping, name=name)
    assert scenario.allocator_name == "px4"
    return scenario


def hover_figures(name: str, **simulation: object):
    scenario = calibration_scenario(name, **simulation)
    trajectory = simulate(scenario)
    settled = trajectory.t_s >= SETTLE_S
    return gyro_figures(trajectory.x[settled], scenario.rate_hz), trajectory


def within(values: np.ndarray, bounds: tuple[float, float]) -> bool:
    return bool(np.all((values >= bounds[0]) & (values <= bounds[1])))


@pytest.mark.parametrize("name", FRAMES)
def test_outdoor_hover_matches_real_logs(name):
    """Flight figures in the logs' ranges on both frames (measured: MEASURED; the raw figure, the controller's
    40 Hz-filtered input without the 20 Hz low-pass, is 3.06 / 3.31 / 0.62 and 2.90 / 2.97 / 0.63)."""
    figures, trajectory = hover_figures(name)
    flight, band = figures.flight_deg_s, figures.band_deg_s
    print(f"{name}: flight {np.round(flight, 3)}, 10-20 Hz {np.round(band, 3)}, raw "
          f"{np.round(figures.raw_deg_s, 3)} deg/s")
    assert np.all(np.isfinite(trajectory.x))
    assert within(flight[:2], LOG_FLIGHT_ROLL_PITCH) and within(flight[2:], LOG_FLIGHT_YAW), flight
    assert within(band[:2], LOG_BAND_ROLL_PITCH), band
    measured_flight, measured_band = MEASURED[name]
    assert_allclose(np.log(flight / measured_flight), 0.0, atol=np.log(REGRESSION))
    assert_allclose(np.log(band[:2] / measured_band), 0.0, atol=np.log(REGRESSION))


@pytest.mark.parametrize("name", FRAMES)
def test_outdoor_hover_sensor_floor_at_rest_matches_real_logs(name):
    """Motors stopped on the ground (no turbulence, the rotors spun down): what is left is the raw gyro noise
    through the filters, 0.03-0.25 deg/s in the logs' first second with motors off (measured 0.061-0.065 on both
    frames: the density is per sqrt(Hz), so the floor does not depend on the rate; the density itself is pinned
    by tests/mixers/test_environment.py)."""
    scenario = calibration_scenario(name, turbulence_torque_Nm=[0, 0, 0])
    plant = RigidBodyPlant.from_scenario(scenario)
    stop, ones = -plant.hover_speed_squared, np.ones(scenario.frame.motor_count)
    rates = []
    for _ in range(round(20.0 * scenario.rate_hz)):
        plant.step(stop, ones)
        rates.append(plant.rates_rad_s)
    floor = gyro_figures(np.array(rates)[round(scenario.rate_hz):], scenario.rate_hz).flight_deg_s
    print(f"{name}: rest floor {np.round(floor, 3)} deg/s")
    assert within(floor, LOG_REST), floor
