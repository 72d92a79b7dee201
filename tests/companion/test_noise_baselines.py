"""Issue 22's must-show: the default controller through real gyro noise, against PX4's rate loop and INDI.

Each case is a shipped hover scenario with its fault moved to another motor, a seed and a noise (white gyro
noise in deg/s, or the ``outdoor_hover`` environment), flown by the scenario's default controller through
the live chain and by the baselines on the same plant and noise draws (:func:`companion.baselines.compare`);
everything is measured on the true body rates against the same desired response. "PX4" is the better, per
metric, of its stock gains and gains matched to the reference model's bandwidth. The cases here are a few
of the grid ``benchmarks/noise_grid.py`` flies (docs/noise.md has its table); the bounds are the issue's
ratios where the product meets them and strict xfails with the measured figure where it does not.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from companion.baselines import best_px4, compare, noise_case, ratio
from companion.simulation import simulate

pytestmark = pytest.mark.slow

TILT = "max_tilt_after_fault_deg"
RMS = "rms_after_fault_rad_s"
BASELINES = ("px4_rate", "px4_rate_matched", "indi")


#: The 400 Hz scenarios fly 20 s (15 s after the fault) here to keep the suite's time; the grid flies their 35 s.
#: The square wave flies 140 s (40 s after its fault at 100 s, two flips of the command); the grid flies 200 s.
SHORT_S = {"hover_motor_fault_hex_x": 20.0, "hover_motor_fault_quad_x": 20.0, "square_fault_rigid_body": 140.0}


@functools.cache
def flown(name: str, motor: int, seed: int, noise: str, fault: bool = True, cg_offset_m: float = 0.0) -> dict:
    return compare(noise_case(name, motor=motor, seed=seed, noise=noise, fault=fault, cg_offset_m=cg_offset_m,
                              duration_s=SHORT_S.get(name)), BASELINES)


def ratios(result: dict, key: str) -> tuple[float, float]:
    """(product / best PX4, product / INDI) on ``key``."""
    product, baselines = result["product"], result["baselines"]
    to_px4, to_indi = ratio(product, best_px4(baselines, key), key), ratio(product, baselines["indi"], key)
    assert to_px4 is not None and to_indi is not None, result
    return to_px4, to_indi


def case_id(case: tuple) -> str:
    return "-".join(map(str, case))


# (scenario, motor, seed, noise): both hexacopters and the quadrotor, white noise and outdoors.
HALF_PX4_TILT = [
    ("hover_motor_fault", 2, 6, "outdoor_hover"),  # measured tilt / PX4's 0.304, / INDI's 1.297
    ("hover_motor_fault_hex_x", 3, 2, "outdoor_hover"),  # 0.120, 1.068 (20 s flown, SHORT_S)
    ("hover_motor_fault_quad_x", 2, 3, "1"),  # 0.075, 0.910 (20 s)
]


@pytest.mark.parametrize("case", HALF_PX4_TILT, ids=case_id)
def test_after_the_fault_the_default_tilts_at_most_half_as_much_as_px4(case) -> None:
    result = flown(*case)
    assert not result["product"]["diverged"]
    tilt_px4, tilt_indi = ratios(result, TILT)
    print(case, f"tilt / PX4 {tilt_px4:.3f}, / INDI {tilt_indi:.3f}")
    assert tilt_px4 <= 0.5  # grid (seeds 1-10, every motor): 0.07-0.36 outdoors and on hex_x and the quad


@pytest.mark.parametrize("case", [pytest.param(HALF_PX4_TILT[0], marks=pytest.mark.xfail(
    strict=True, reason="measured 1.297 (1.56 deg against INDI's 1.20): indi_on_demand flies PX4's loop for the "
                        "first 50 ms of warm-up and until its detector sees the turbulence, and the rate loop keeps "
                        "that tilt (INDI from the first step: 0.947)")), *HALF_PX4_TILT[1:]], ids=case_id)
def test_after_the_fault_the_default_tilts_about_as_little_as_indi(case) -> None:
    tilt_indi = ratios(flown(*case), TILT)[1]
    print(case, f"tilt / INDI {tilt_indi:.3f}")
    assert tilt_indi <= 1.1  # measured 1.068 (hex_x outdoors), 0.910 (the quad at 1 deg/s)


@pytest.mark.xfail(strict=True, reason="measured 0.76 (1.76 deg against PX4's matched gains' 2.33): with 1 deg/s of "
                                       "white noise and a rate loop only, the tilt is the random walk of the gyro "
                                       "noise that every rate loop integrates, 1.64-1.68 deg on these draws without "
                                       "any fault; half of PX4's is below it (next test; grid, seeds 1-10: 10 of 60 "
                                       "cases above 0.5, 0.50-0.94, on seeds 4-7)")
def test_after_the_fault_half_px4s_tilt_at_1_deg_s_at_100_hz() -> None:
    assert ratios(flown("hover_motor_fault", 5, 4, "1"), TILT)[0] <= 0.5


def test_with_white_noise_the_tilt_is_the_random_walk_every_rate_loop_shares() -> None:
    """Why the case above is beyond any rate controller. Below its bandwidth a rate loop makes the measured rate
    follow the command, so the true rate follows minus the gyro noise, and the tilt (no attitude loop) is the
    noise's integral: the same for every loop on the same draws. The fault adds nothing to the default's tilt; the
    issue's target, half of PX4's tilt with the fault, lies below that random walk."""
    faulty, calm = flown("hover_motor_fault", 5, 4, "1"), flown("hover_motor_fault", 5, 4, "1", fault=False)
    walk = [calm["product"]["max_tilt_deg"], *(calm["baselines"][name]["max_tilt_deg"] for name in BASELINES)]
    print("no-fault tilts", walk, "default with the fault", faulty["product"][TILT])
    assert max(walk) / min(walk) < 1.05  # measured 1.64-1.68 deg: the default, PX4 stock and matched, INDI
    assert faulty["product"][TILT] / calm["product"]["max_tilt_deg"] < 1.1  # measured 1.76 / 1.64 (1.60 at 3 Hz)
    assert 0.5 * float(best_px4(faulty["baselines"], TILT)[TILT]) < min(walk)  # measured 1.17 < 1.64


def test_after_the_fault_rms_at_most_three_quarters_of_px4s_on_the_quad_at_1_deg_s() -> None:
    rms_px4, rms_indi = ratios(flown("hover_motor_fault_quad_x", 2, 3, "1"), RMS)
    assert rms_px4 <= 0.75  # measured 0.249 (20 s); grid on hex_x up to 1 deg/s (35 s): 0.23-0.57
    assert rms_indi <= 1.02  # measured 1.010: PX4's loop flies the first 20-60 ms after the fault, until the switch,
    # and over these 15 s the quiet phase has barely begun


@pytest.mark.xfail(strict=True, reason="measured: RMS 0.94 of the best PX4's on the paper's hexacopter outdoors "
                                       "(grid, seeds 1-10: 0.885-0.995; 0.728-0.864 on hex_x and the quad), "
                                       "0.76-1.21 at 0.5-1 deg/s at 100 Hz: INDI's "
                                       "measured-acceleration term feeds the gyro noise to the motors (less once "
                                       "the quiet phase eases it); PX4's soft, filtered PID does not (docs/noise.md)")
def test_after_the_fault_rms_at_most_three_quarters_of_px4s_outdoors() -> None:
    assert ratios(flown("hover_motor_fault", 2, 6, "outdoor_hover"), RMS)[0] <= 0.75


@pytest.mark.xfail(strict=True, reason="measured 1.002 outdoors on hex_x (grid, seeds 1-10: 1.001-1.006 outdoors; "
                                       "with white noise the quiet phase wins, at most 1 in all 480 cases): PX4's "
                                       "loop flies until the detector sees the fault, turbulence keeps the stock "
                                       "INDI, and the learnt allocation adds nothing to its RMS (INDI's increments "
                                       "already cancel the lost motor; the allocation's gain is in tilt, EFF_i and "
                                       "the fall-back)")
def test_after_the_fault_rms_at_most_indis() -> None:
    assert ratios(flown("hover_motor_fault_hex_x", 3, 2, "outdoor_hover"), RMS)[1] <= 1.0


def test_at_2_deg_s_the_default_tilts_less_than_px4() -> None:
    result = flown("hover_motor_fault_hex_x", 2, 8, "2")
    assert not result["product"]["diverged"]
    # Measured 0.201 (20 s; 0.130 with the quiet phase at 3 Hz); grid (35 s): 0.12-0.42 hex_x, 0.63 paper hex median.
    assert ratios(result, TILT)[0] <= 1.0


@pytest.mark.xfail(strict=True, reason="measured 1.21 at 2 deg/s on the paper's hexacopter (grid, seeds 1-10: "
                                       "1.19-1.34 of PX4's RMS; 1.51-1.82 before the quiet phase); hex_x within it in "
                                       "all 60 grid cases (0.80 median, 0.911 worst) and the quad in all 40 (0.39)")
def test_at_2_deg_s_rms_at_most_px4s() -> None:
    assert ratios(flown("hover_motor_fault", 2, 1, "2"), RMS)[0] <= 1.0


def test_square_wave_noise_free_rms_at_most_three_quarters_of_px4s() -> None:
    """The square-wave command (5 deg/s, flipping every 20 s) with motor 3 from 0.7 to 0.4 at 100 s; its tilt is the
    commanded rotation (109 deg), not a measure here."""
    result = flown("square_fault_rigid_body", 3, 1, "0")
    assert not result["product"]["diverged"]
    rms_px4, rms_indi = ratios(result, RMS)
    assert rms_px4 <= 0.75  # measured 0.494 (140 s); grid (200 s, every motor, seeds 1-10): 0.45-0.54
    assert rms_indi <= 1.01  # measured 1.000; grid 1.000-1.002


@pytest.mark.xfail(strict=True, reason="measured 0.798 of PX4's matched gains (140 s; 0.950 with the quiet phase at "
                                       "3 Hz, 1.115 before it; grid over 200 s before it, every motor, seeds 1-10: "
                                       "1.07-1.33 at 1 deg/s; 0.821 at 1.5 Hz on seed 1's six motors): at 100 Hz "
                                       "INDI's measured acceleration feeds the gyro noise to the motors")
def test_square_wave_at_1_deg_s_rms_at_most_three_quarters_of_px4s() -> None:
    assert ratios(flown("square_fault_rigid_body", 3, 1, "1"), RMS)[0] <= 0.75


def test_the_default_never_diverges_at_4_deg_s() -> None:
    trajectory = simulate(noise_case("hover_motor_fault", motor=5, seed=11, noise=4.0))
    assert np.all(np.isfinite(trajectory.x)) and np.abs(trajectory.true_rates_rad_s).max() < 1.0
    assert trajectory.chain is not None and trajectory.chain["fallbacks"] == 0


def test_without_a_fault_outdoors_rms_within_1_1_of_px4s() -> None:
    result = flown("hover_motor_fault_hex_x", 1, 12, "outdoor_hover", fault=False)
    assert ratios(result, "rms_rad_s")[0] <= 1.1  # measured 0.77 (20 s)


@pytest.mark.parametrize("name", ["hover_motor_fault", "hover_motor_fault_hex_x"])
def test_without_a_fault_at_1_deg_s_rms_within_1_1_of_px4s(name) -> None:
    """indi_on_demand flies PX4's stock loop while nothing disturbs the vehicle (INDI alone: 4.1 and 2.7 times)."""
    result = flown(name, 1, 12, "1", fault=False)
    assert ratios(result, "rms_rad_s")[0] <= 1.1  # measured 0.999 and 0.992


def test_a_centre_of_gravity_1_cm_off_is_no_worse_than_px4() -> None:
    result = flown("hover_motor_fault_hex_x", 1, 13, "outdoor_hover", fault=False, cg_offset_m=0.01)
    assert ratios(result, "rms_rad_s")[0] <= 1.0  # measured 0.885 (20 s; 0.61 over 35 s, 0.09 noise-free)
    assert ratios(result, "max_tilt_deg")[0] <= 1.0  # measured 0.107 (20 s; 0.03 over 35 s)
