"""Frames and the effectiveness matrix (mixers.geometry)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mixers.errors import ConfigError
from mixers.geometry import (
    GRAVITY_M_S2,
    cos_sin_deg,
    effectiveness_matrix,
    frame_from_mapping,
    hover_speed_squared,
    load_frame,
    shipped_frames,
)

K_L, K_D, L = 8e-5, 6e-6, 1.0
S3 = math.sqrt(3.0) / 2.0

# Eq. (21) of the paper, written out entry by entry.
PAPER_M = np.array([
    [0.0, S3 * L * K_L, S3 * L * K_L, 0.0, -S3 * L * K_L, -S3 * L * K_L],
    [L * K_L, 0.5 * L * K_L, -0.5 * L * K_L, -L * K_L, -0.5 * L * K_L, 0.5 * L * K_L],
    [-K_D, K_D, -K_D, K_D, -K_D, K_D],
])


def test_paper_hexacopter_gives_eq_21():
    M = effectiveness_matrix(load_frame("paper_hexacopter"))
    # Exact up to the last bit of the products (rtol one ulp-ish, atol 0: zeros must be zeros).
    assert_allclose(M, PAPER_M, rtol=1e-15, atol=0.0)
    # Columns 4-6 are exactly the negatives of columns 1-3: the source of the theta_hat symmetry.
    assert np.array_equal(M[:, 3:], -M[:, :3])


def test_paper_M_spectrum_matches_reference():
    M = effectiveness_matrix(load_frame("paper_hexacopter"))
    # docs/reference.md section 1: eig(M M^T) = {2.16e-10, 1.92e-8, 1.92e-8}, printed to 3 digits.
    assert_allclose(np.sort(np.linalg.eigvalsh(M @ M.T)), [2.16e-10, 1.92e-8, 1.92e-8], rtol=5e-3)


def test_hex_x_hand_derived():
    frame = load_frame("hex_x")
    M = effectiveness_matrix(frame)
    arm, k_l, k_d = 0.215, 8.54858e-6, 1.367773e-7
    # Rotor 1 at azimuth 30 deg (front-right), ccw: x = arm cos30, y = arm sin30.
    # roll = -y k_l, pitch = x k_l, yaw = +k_d.
    assert_allclose(M[:, 0], [-0.5 * arm * k_l, S3 * arm * k_l, k_d], rtol=1e-14)
    # Rotor 2 at 90 deg (right), cw: pure negative roll, yaw -k_d.
    assert_allclose(M[:, 1], [-arm * k_l, 0.0, -k_d], rtol=1e-14, atol=1e-30)
    # Rotor 5 at 270 deg (left), ccw.
    assert_allclose(M[:, 4], [arm * k_l, 0.0, k_d], rtol=1e-14, atol=1e-30)
    # Symmetric frame: every row sums to zero (allocations keep total thrust).
    assert_allclose(M.sum(axis=1), 0.0, atol=1e-20)


def test_quad_x_hand_derived():
    M = effectiveness_matrix(load_frame("quad_x"))
    arm, k_l, k_d = 0.25, 5.84e-6, 3.504e-7
    c = math.sqrt(0.5) * arm * k_l
    expected = np.array([
        [-c, -c, c, c],      # rotors at 45, 135, 225, 315 deg: right side rolls negative
        [c, -c, -c, c],      # front rotors pitch up (positive)
        [k_d, -k_d, k_d, -k_d],
    ])
    assert_allclose(M, expected, rtol=1e-14)


@pytest.mark.parametrize("name", shipped_frames())
def test_every_shipped_frame_is_full_rank_and_hovers(name):
    frame = load_frame(name)
    M = effectiveness_matrix(frame)
    assert M.shape == (3, frame.motor_count)
    assert np.linalg.matrix_rank(M) == 3
    hover = hover_speed_squared(frame)
    # Hand-derived for symmetric frames: w^2 = m g / (l k_l), and zero moment.
    k_l = frame.rotors[0].thrust_coefficient
    assert_allclose(hover, frame.mass_kg * GRAVITY_M_S2 / (frame.motor_count * k_l), rtol=1e-12)
    assert_allclose(M @ hover, 0.0, atol=1e-12)


def test_shipped_frames_include_the_required_ones():
    assert {"paper_hexacopter", "hex_x", "hex_plus", "quad_x", "octo_x"} <= set(shipped_frames())


def test_frame_by_path(tmp_path):
    path = tmp_path / "tri.yaml"
    path.write_text(
        "name: custom\ninertia_kg_m2: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]\nthrust_coefficient: 1.0e-5\n"
        "drag_coefficient: 1.0e-7\nmax_rotor_speed_rad_s: 900\nmotor_time_constant_s: 0.02\n"
        "rotors:\n  - {position_m: [0.2, 0.1], spin: ccw}\n  - {position_m: [-0.2, 0.1], spin: cw}\n"
        "  - {position_m: [0.0, -0.3], spin: ccw}\n  - {azimuth_deg: 90, arm_length_m: 0.25, spin: cw}\n"
    )
    frame = load_frame(path)
    M = effectiveness_matrix(frame)
    assert_allclose(M[:, 0], [-0.1e-5, 0.2e-5, 1e-7], rtol=1e-12)
    assert_allclose(M[:, 3], [-0.25e-5, 0.0, -1e-7], rtol=1e-12, atol=1e-25)
    assert frame.mass_kg is None
    with pytest.raises(ConfigError, match="mass_kg is needed"):
        hover_speed_squared(frame)


def test_cos_sin_deg_exact_and_symmetric():
    assert cos_sin_deg(60.0) == (0.5, S3)
    assert cos_sin_deg(-60.0) == (0.5, -S3)
    for angle in (0.0, 22.5, 30.0, 45.0, 60.0, 67.5, 71.3):
        c, s = cos_sin_deg(angle)
        if angle != 71.3:  # 71.3 + 180 is not exact in binary, so its symmetry is only to 1 ulp
            assert cos_sin_deg(angle + 180.0) == (-c, -s)
        assert_allclose((c, s), (math.cos(math.radians(angle)), math.sin(math.radians(angle))), rtol=0, atol=2e-16)


BASE = {
    "name": "x", "inertia_kg_m2": [1.0, 1.0, 2.0], "arm_length_m": 0.2, "thrust_coefficient": 1e-5,
    "drag_coefficient": 1e-7, "max_rotor_speed_rad_s": 900.0, "motor_time_constant_s": 0.02,
    "rotors": [{"azimuth_deg": a, "spin": s} for a, s in ((45, "ccw"), (135, "cw"), (225, "ccw"), (315, "cw"))],
}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"thrust_coefficient": -1.0}, r"frame.thrust_coefficient: must be > 0, found -1.0"),
        ({"inertia_kg_m2": [1.0, 1.0]}, r"inertia_kg_m2: expected 3 entries, found 2"),
        ({"inertia_kg_m2": [1.0, -1.0, 1.0]}, "positive definite"),
        ({"max_rotor_speed_rad_s": float("nan")}, "max_rotor_speed_rad_s: expected a finite number, found nan"),
        ({"rotors": [{"azimuth_deg": 0, "spin": "left"}]}, r"rotors\[0\].spin: 'left' is not one of ccw, cw"),
        ({"rotors": [{"azimuth_deg": 0, "spin": "cw"}, {"azimuth_deg": 180, "spin": "ccw"}]}, "rank 1, 3 is needed"),
        ({"rotors": []}, "at least one rotor"),
        ({"rotors": [{"azimuth_deg": 0, "spin": "cw", "position_m": [1, 0]}] * 4}, "either position_m or azimuth_deg"),
    ],
)
def test_frame_errors_name_the_field(change, message):
    with pytest.raises(ConfigError, match=message):
        frame_from_mapping({**BASE, **change})


def test_unknown_frame_name_lists_known():
    with pytest.raises(ConfigError, match=r"no such shipped frame .*paper_hexacopter"):
        load_frame("dodecacopter")
