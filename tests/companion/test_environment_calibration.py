"""The ``outdoor_hover`` environment against real flight logs (docs/environment.md, "Calibration").

A fault-free hover of each shipped hexacopter scenario, flown by PX4's rate controller with the profile on,
analysed with the real-log method (:func:`mixers.spectra.gyro_figures`), must show what healthy vehicles from
30 g to 3 kg show at the rate-controller input (/work/shared/real_flight_data.md section 3): 2-4 deg/s RMS on
roll and pitch above 2 Hz after the 20 Hz low-pass, 0.3-1 deg/s of it in 10-20 Hz, 0.4-0.8 deg/s on yaw.

PX4's rate controller (``mixers/feedback/px4_rate.py``, feedback ``px4_rate`` with allocator ``px4``) is being
written in parallel. Until the registry has it, the calibration flies TEMPORARY_PID below, a throwaway stand-in;
the test is parametrised over the laws present, so ``px4_rate`` is flown by name as soon as it is registered.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.simulation import simulate
from mixers.allocation import ALLOCATORS
from mixers.controller import RateController, make_controller
from mixers.feedback import FEEDBACK_LAWS
from mixers.feedback.base import plant_prediction_error
from mixers.fields import load_yaml_mapping
from mixers.geometry import Frame, effectiveness_matrix, thrust_vector
from mixers.plants import RigidBodyPlant
from mixers.scenario import Scenario, resolve_scenario_path, scenario_from_mapping
from mixers.spectra import gyro_figures

FRAMES = ["hover_motor_fault", "hover_motor_fault_hex_x"]  # paper_hexacopter 100 Hz, hex_x 400 Hz
TEMPORARY_PID = "temporary_px4_like_pid"
LAWS = [TEMPORARY_PID] + (["px4_rate"] if "px4_rate" in FEEDBACK_LAWS else [])
DURATION_S = 30.0
SETTLE_S = 2.0  # left out: the integrators wind up to the hover trim's rounding, the filters start


# ---------------------------------------------------------------------------------------------------------------
# TEMPORARY: a PX4-like rate PID for the calibration until mixers/feedback/px4_rate.py lands on main. Remove it
# then (and TEMPORARY_PID from LAWS). Not PX4's law: no saturation anti-windup, no I-term factor, no thrust model.

#: MC_{ROLL,PITCH,YAW}RATE_{P,I,D} and MC_*_INT_LIM defaults (baselines.md 1.3), normalised torque units.
PX4_P, PX4_I, PX4_D, PX4_INT_LIM = np.array([0.15, 0.15, 0.2]), np.array([0.2, 0.2, 0.1]), \
    np.array([0.003, 0.003, 0.0]), np.array([0.3, 0.3, 0.3])
PX4_DGYRO_CUTOFF_HZ = 20.0  # IMU_DGYRO_CUTOFF, first order on the rate's finite difference (baselines.md 1.2)
PX4_YAW_TQ_CUTOFF_HZ = 2.0  # MC_YAW_TQ_CUTOFF, first order on the yaw torque


def px4_torque_unit_Nm(frame: Frame) -> np.ndarray:
    """N m per normalised torque unit [roll, pitch, yaw] of PX4's allocator (baselines.md 1.4): the scales of
    the pseudo-inverse of the effectiveness per unit motor command (thrust linear in command, T_max each)."""
    speed_sq = frame.max_rotor_speed_rad_s**2
    mix = np.linalg.pinv(np.vstack([effectiveness_matrix(frame), thrust_vector(frame)]) * speed_sq)
    nonzero = np.count_nonzero(np.abs(mix[:, :2]) > 1e-3 * np.abs(mix[:, :2]).max(), axis=0)
    roll_pitch = max(math.sqrt(np.sum(mix[:, axis] ** 2) / (nonzero[axis] / 2.0)) for axis in (0, 1))
    return 1.0 / np.array([roll_pitch, roll_pitch, mix[:, 2].max()])


class TemporaryPx4LikePid:
    """TEMPORARY. ``tau = Kp e + I - Kd w'_f`` per axis (N m), ``e = r - x``, ``I <- clip(I + Ki e dt, +-lim)``
    after the output, ``w'_f`` the 20 Hz first-order low-pass of the rate's finite difference, the yaw torque
    low-passed at 2 Hz: PX4's stock gains times :func:`px4_torque_unit_Nm`."""

    name: ClassVar[str] = TEMPORARY_PID

    def __init__(self, frame: Frame, period_s: float, B: np.ndarray) -> None:
        unit = px4_torque_unit_Nm(frame)
        self._kp, self._ki, self._kd, self._limit = PX4_P * unit, PX4_I * unit, PX4_D * unit, PX4_INT_LIM * unit
        self._dt, self._B = period_s, B
        self._alpha_d = period_s / (period_s + 1.0 / (2.0 * math.pi * PX4_DGYRO_CUTOFF_HZ))
        self._alpha_yaw = period_s / (period_s + 1.0 / (2.0 * math.pi * PX4_YAW_TQ_CUTOFF_HZ))
        self.reset()

    @property
    def desired(self) -> np.ndarray:
        return self._r

    @property
    def error(self) -> np.ndarray:
        return self._e

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        self._x_prev[...] = self._x if self._started else x
        self._x[...] = x
        self._started = True
        self._accel += self._alpha_d * ((x - self._x_prev) / self._dt - self._accel)
        self._r[...] = r
        np.subtract(x, r, out=self._e)
        out[...] = -self._kp * self._e + self._integral - self._kd * self._accel
        self._yaw += self._alpha_yaw * (out[2] - self._yaw)
        out[2] = self._yaw
        self._integral = np.clip(self._integral - self._ki * self._e * self._dt, -self._limit, self._limit)
        self._tau[...] = out
        return out

    def settle(self) -> None:
        self._tau_prev[...] = self._tau

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """No anti-windup (hover never saturates)."""

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        return plant_prediction_error(self._B, self._x_prev, self._x, self._tau_prev, out)

    def resync(self, x: np.ndarray) -> None:
        self._x[...] = x

    def reset(self) -> None:
        self._x, self._x_prev, self._r, self._e = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        self._accel, self._integral, self._tau, self._tau_prev = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        self._yaw = 0.0
        self._started = False

# END TEMPORARY
# ---------------------------------------------------------------------------------------------------------------


def calibration_scenario(name: str, law: str, *, seed: int = 1, **simulation: object) -> Scenario:
    """The shipped hover ``name`` without its fault, under ``outdoor_hover`` (``simulation`` overrides keys),
    allocated by PX4's allocator when flown by ``px4_rate``, else by the pseudo-inverse (moments and thrust)."""
    mapping = load_yaml_mapping(resolve_scenario_path(name), "scenario")
    mapping.pop("faults", None)
    mapping["duration_s"] = DURATION_S
    allocator = "px4" if law == "px4_rate" and "px4" in ALLOCATORS else "pseudo_inverse"
    mapping["allocation"] = {"allocator": allocator, "axes": "moments_and_thrust"}
    if law != TEMPORARY_PID:
        mapping["controller"] = {"feedback": law}
    mapping["simulation"] = {**mapping.get("simulation", {}), "environment": "outdoor_hover", "seed": seed,
                             **simulation}
    return scenario_from_mapping(mapping, name=name)


def controller_for(scenario: Scenario, law: str) -> RateController:
    design = scenario.design()
    if law != TEMPORARY_PID:
        return scenario.controller(design)
    inputs = scenario.virtual_inputs(design)
    command_map = scenario.command_map()
    assert command_map is not None
    u_min, u_max = command_map.limits(inputs.speeds)
    feedback = TemporaryPx4LikePid(scenario.frame, scenario.period_s, design.B)
    return make_controller(design, inputs, allocator="pseudo_inverse", feedback=feedback, u_min=u_min, u_max=u_max)


def hover_figures(name: str, law: str, **simulation: object):
    scenario = calibration_scenario(name, law, **simulation)
    trajectory = simulate(scenario, design=scenario.design(), controller=controller_for(scenario, law))
    settled = trajectory.t_s >= SETTLE_S
    return gyro_figures(trajectory.x[settled], scenario.rate_hz), trajectory


#: Healthy vehicles' figures at the rate-controller input (real_flight_data.md section 3), deg/s [low, high].
LOG_FLIGHT_ROLL_PITCH, LOG_BAND_ROLL_PITCH, LOG_FLIGHT_YAW, LOG_REST = (2.0, 4.0), (0.3, 1.0), (0.4, 0.8), (0.03, 0.25)
#: Measured with seed 1: flight roll, pitch, yaw and 10-20 Hz roll, pitch (deg/s); over seeds 1-6 each spreads by at
#: most +-7 %. Held within a factor REGRESSION of them, so a 2x change fails even where the logs' range would pass.
MEASURED = {
    ("hover_motor_fault", TEMPORARY_PID): ([3.04, 3.29, 0.605], [0.474, 0.528]),
    ("hover_motor_fault_hex_x", TEMPORARY_PID): ([2.83, 2.90, 0.594], [0.541, 0.529]),
}
REGRESSION = 1.4


def within(values: np.ndarray, bounds: tuple[float, float]) -> bool:
    return bool(np.all((values >= bounds[0]) & (values <= bounds[1])))


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("name", FRAMES)
def test_outdoor_hover_matches_real_logs(name, law):
    """Flight figures in the logs' ranges on both frames (measured: MEASURED; the raw figure, the controller's
    40 Hz-filtered input without the 20 Hz low-pass, is 3.06 / 3.31 / 0.62 and 2.90 / 2.97 / 0.63)."""
    figures, trajectory = hover_figures(name, law)
    flight, band = figures.flight_deg_s, figures.band_deg_s
    print(f"{name} {law}: flight {np.round(flight, 3)}, 10-20 Hz {np.round(band, 3)}, raw "
          f"{np.round(figures.raw_deg_s, 3)} deg/s")
    assert np.all(np.isfinite(trajectory.x))
    assert within(flight[:2], LOG_FLIGHT_ROLL_PITCH) and within(flight[2:], LOG_FLIGHT_YAW), flight
    assert within(band[:2], LOG_BAND_ROLL_PITCH), band
    if (name, law) in MEASURED:
        measured_flight, measured_band = MEASURED[name, law]
        assert_allclose(np.log(flight / measured_flight), 0.0, atol=np.log(REGRESSION))
        assert_allclose(np.log(band[:2] / measured_band), 0.0, atol=np.log(REGRESSION))


@pytest.mark.parametrize("name", FRAMES)
def test_outdoor_hover_sensor_floor_at_rest_matches_real_logs(name):
    """Motors stopped on the ground (no turbulence, the rotors spun down): what is left is the raw gyro noise
    through the filters, 0.03-0.25 deg/s in the logs' first second with motors off (measured 0.061-0.065 on both
    frames: the density is per sqrt(Hz), so the floor does not depend on the rate; the density itself is pinned
    by tests/mixers/test_environment.py)."""
    scenario = calibration_scenario(name, TEMPORARY_PID, turbulence_torque_Nm=[0, 0, 0])
    plant = RigidBodyPlant.from_scenario(scenario)
    stop, ones = -plant.hover_speed_squared, np.ones(scenario.frame.motor_count)
    rates = []
    for _ in range(round(20.0 * scenario.rate_hz)):
        plant.step(stop, ones)
        rates.append(plant.rates_rad_s)
    floor = gyro_figures(np.array(rates)[round(scenario.rate_hz):], scenario.rate_hz).flight_deg_s
    print(f"{name}: rest floor {np.round(floor, 3)} deg/s")
    assert within(floor, LOG_REST), floor
