"""Nominal and oracle factor tables (mixers.ardupilot) against ArduPilot's own factors."""

import math

import numpy as np
import pytest

from mixers.ardupilot import nominal_factor_table, oracle_factor_table, wrench_per_output
from mixers.errors import ConfigError
from mixers.geometry import load_frame

# AP_MotorsMatrix.cpp, setup_hexa_matrix, MOTOR_FRAME_TYPE_X and setup_quad_matrix, MOTOR_FRAME_TYPE_X:
# {angle_deg, yaw factor (CW -1, CCW +1), testing order}, as printed there.
AP_HEXA_X = [(90, -1, 2), (-90, 1, 5), (-30, -1, 6), (150, 1, 3), (30, 1, 1), (-150, -1, 4)]
AP_QUAD_X = [(45, 1, 1), (-135, 1, 3), (-45, -1, 4), (135, -1, 2)]


def ardupilot_factors(motors):
    """add_motor (roll cos(angle + 90), pitch cos(angle)) then normalise_rpy_factors, in float32 as ArduPilot."""
    raw = np.array([[math.cos(math.radians(a + 90)), math.cos(math.radians(a)), yaw, 1.0] for a, yaw, _ in motors],
                   dtype=np.float32)
    for column in range(3):
        raw[:, column] *= np.float32(0.5) / np.abs(raw[:, column]).max()
    return raw.astype(float)


@pytest.mark.parametrize(("frame_name", "motors"), [("hex_x", AP_HEXA_X), ("quad_x", AP_QUAD_X)])
def test_nominal_table_matches_ardupilots_factors(frame_name, motors):
    frame = load_frame(frame_name)
    ours = nominal_factor_table(frame)
    theirs = ardupilot_factors(motors)
    # our frames list rotors clockwise by azimuth; pair each with ArduPilot's motor at the same angle
    azimuths = [math.degrees(math.atan2(r.position_m[1], r.position_m[0])) % 360 for r in frame.rotors]
    for row, azimuth in zip(ours, azimuths, strict=True):
        index = [i for i, (a, _, _) in enumerate(motors) if abs((a - azimuth + 180) % 360 - 180) < 1e-6]
        assert len(index) == 1
        np.testing.assert_allclose(row, theirs[index[0]], rtol=0, atol=1e-6)  # float32 cosf


def test_nominal_table_scales():
    table = nominal_factor_table(load_frame("octo_x"))
    assert np.abs(table[:, :3]).max(axis=0).tolist() == [0.5, 0.5, 0.5]
    assert table[:, 3].tolist() == [1.0] * 8


def test_oracle_restores_the_nominal_wrench_per_virtual_command():
    frame = load_frame("hex_x")
    lam = np.array([1.0, 1.0, 0.6, 1.0, 1.0, 1.0])
    m_t = wrench_per_output(frame)
    wanted = m_t @ nominal_factor_table(frame)
    got = (m_t * lam) @ oracle_factor_table(frame, lam)
    scale = np.abs(wanted).max()
    np.testing.assert_allclose(got[:, :3], wanted[:, :3], rtol=0, atol=1e-12 * scale)  # roll, pitch, yaw columns
    np.testing.assert_allclose(got[:3, 3], 0.0, atol=1e-12 * scale)  # throttle still gives no moment
    assert got[3, 3] < wanted[3, 3]  # throttle column scaled to a largest factor of 1: less thrust per throttle
    assert oracle_factor_table(frame, lam)[:, 3].max() == 1.0


def test_oracle_of_an_intact_vehicle_is_the_nominal_table():
    frame = load_frame("quad_x")
    np.testing.assert_allclose(oracle_factor_table(frame, np.ones(4)), nominal_factor_table(frame), atol=1e-12)


def test_oracle_refuses_what_no_table_can_fix():
    frame = load_frame("quad_x")
    with pytest.raises(ConfigError, match="rank 3"):
        oracle_factor_table(frame, np.array([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ConfigError, match="effectiveness: expected 4 values"):
        oracle_factor_table(frame, np.array([1.0, 1.2, 1.0, 1.0]))
