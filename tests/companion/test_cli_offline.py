"""`companion design` and `companion simulate` as a user runs them (subprocess, installed script)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose


@pytest.fixture
def companion(run_cli):
    return lambda *args, cwd=None: run_cli("companion", *args, cwd=cwd)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("target", ["paper", "paper_hexacopter"])
def test_design_json_keys_and_values(companion, target):
    result = companion("design", target, "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    # The README's keys, spelled exactly, and no others (the first eight are checked by value below).
    assert set(data) == {"M", "A_r", "B_r", "K1", "K2", "P", "m_star", "eta0_max", "A", "B", "R", "period_s",
                         "r_star", "x_r_star", "M_T", "moment_scale", "thrust_scale_per_N", "thrust_N",
                         "thrust_star_N", "m_star_T", "eta0_max_T"}
    # Values as in docs/reference.md section 1, at the precision printed there (half a unit of
    # the last digit); the design itself is checked in tests/mixers/test_design.py.
    assert np.array(data["M"]).shape == (3, 6)
    paper_k = [[6.7732, 18.8980, 0], [-18.8980, 6.7732, 0], [0, 0, 1.3930]]
    assert_allclose(data["K1"], paper_k, rtol=0, atol=5e-5)
    assert_allclose(data["K2"], paper_k, rtol=0, atol=5e-5)
    assert_allclose(data["A_r"], [[0.9323, -0.1890, 0], [0.1890, 0.9323, 0], [0, 0, 0.9900]], rtol=0, atol=5e-5)
    assert_allclose(data["P"], np.diag([10.5083, 10.5083, 50.5017]), rtol=0, atol=5e-5)
    assert_allclose(data["B_r"], np.array(data["B"]) @ np.array(data["K2"]), rtol=1e-14)  # B_r = B K2
    assert_allclose(data["m_star"], 124.764, rtol=0, atol=5e-4)
    assert_allclose(data["eta0_max"], 8.349e5, rtol=0, atol=50)


@pytest.mark.timeout(120)
def test_design_text_output(companion):
    result = companion("design", "hex_x")
    assert result.returncode == 0, result.stderr
    assert "eta0_max" in result.stdout and "K1 =" in result.stdout


@pytest.mark.timeout(120)
def test_simulate_from_any_directory_with_outputs(companion, tmp_path):
    csv_path, png_path = tmp_path / "t.csv", tmp_path / "t.png"
    result = companion("simulate", "paper", "--json", "--trajectory", str(csv_path), "--plot", str(png_path),
                       cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["eta0"] == 8.3585e5
    assert_allclose(summary["eta0_max"], 8.349e5, rtol=0, atol=50)
    # Measured: RMS 5.2931e-3, final 2.357e-4 rad/s (README: 2.4e-4); 1 % covers other BLAS builds.
    assert_allclose(summary["rms_error_rad_s"], 5.2931e-3, rtol=1e-2)
    assert_allclose(summary["final_error_rad_s"], 2.357e-4, rtol=1e-2)
    theta = np.array(summary["theta_hat"])
    assert theta.shape == (6, 3) and np.abs(theta).max() > 1.0
    assert np.array_equal(theta[3:], -theta[:3]), "rows 4-6 are exactly minus rows 1-3 (README)"
    assert "at or above the bound" in result.stderr  # the override is logged
    assert csv_path.read_text().splitlines()[0].startswith("t,x_1,x_2,x_3,xr_1")
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


STABLE_HEADER = ("vehicle: paper_hexacopter\nrate_hz: 10\nduration_s: 5\n"
                 "reference_model: {continuous_A: [[-1,0,0],[0,-1,0],[0,0,-1]]}\n")
UNSTABLE_HEADER = ("vehicle: paper_hexacopter\nrate_hz: 10\nduration_s: 5\n"
                   "reference_model: {continuous_A: [[1,0,0],[0,-1,0],[0,0,-1]]}\n")


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("text", "message"),
    [
        (STABLE_HEADER
         + "reference: {type: constant, value_deg_s: [5, 5, 5]}\nadaptation: {eta0: 1.0e9}\n",
         "eta0: 1e+09 is at or above the learning-rate bound"),
        (STABLE_HEADER
         + "reference: {type: constant, value_deg_s: [5, 5, 5]}\nadaptation: {eta0: max}\nspeed: 3\n",
         "scenario: unknown key 'speed'"),
        (STABLE_HEADER
         + "referense: {type: constant, value_deg_s: [5, 5, 5]}\nadaptation: {eta0: max}\n",
         "scenario.reference: missing (required) (found unknown key 'referense': a typo?)"),
        (UNSTABLE_HEADER
         + "reference: {type: constant, value_deg_s: [5, 5, 5]}\nadaptation: {eta0: max}\n", "A_r: not Schur"),
    ],
)
def test_simulate_bad_input_exits_2_naming_the_problem(companion, tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = companion("simulate", str(path))
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.timeout(120)
def test_simulate_eta0_max_runs_below_the_bound(companion, tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("vehicle: paper_hexacopter\nrate_hz: 10\nduration_s: 60\n"
                    "reference_model: {continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]}\n"
                    "reference: {type: constant, value_deg_s: [5, 5, 5]}\neffectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]\n"
                    "adaptation: {eta0: max}\n")
    result = companion("simulate", str(path), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["eta0"] < summary["eta0_max"]
    assert_allclose(summary["eta0"], 8.349e5, rtol=0, atol=50)  # 4 printed digits
    # Measured 2.36e-4 rad/s at 60 s, as with the paper's eta0 (0.11 % apart): 1 % margin.
    assert_allclose(summary["final_error_rad_s"], 2.357e-4, rtol=1e-2)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("args", "message"), [
    (("design", "hex_x", "--rate-hz", "0"), "argument --rate-hz: expected a number > 0, found '0'"),
    (("design", "hex_x", "--rate-hz", "nan"), "argument --rate-hz: expected a number > 0, found 'nan'"),
    (("run", "--max-steps", "-3"), "argument --max-steps: expected a whole number > 0, found '-3'"),
    (("design", "no_such_frame"), "frame 'no_such_frame': no such shipped frame"),
])
def test_bad_options_name_the_option_and_value(companion, args, message):
    result = companion(*args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.timeout(120)
def test_simulate_rigid_body_scenario(companion, tmp_path):
    path = tmp_path / "rb.yaml"
    path.write_text("vehicle: hex_x\nmodel: rigid_body\nrate_hz: 250\nduration_s: 10\n"
                    "reference_model: {continuous_A: [[-5, 0, 0], [0, -5, 0], [0, 0, -2]]}\n"
                    "reference: {type: square, amplitude_deg_s: [10, 10, 5], frequency_hz: [0.2, 0.2, 0.2]}\n"
                    "adaptation: {eta0: max}\n")
    result = companion("simulate", str(path), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["model"] == "rigid_body" and summary["steps"] == 2500
    # Nonlinear plant with motor lag, the rigid body's default controller (INDI, adaptive): measured RMS
    # 4.47e-3 rad/s, a quarter of a tenth of the 10 deg/s command; 1.5 times that.
    assert summary["feedback"] == "indi_on_demand" and summary["allocator"] == "adaptive"
    assert summary["rms_error_rad_s"] < 6.7e-3


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", [["simulate", "paper"], ["run", "--scenario", "paper"], ["demo"]])
def test_plot_without_matplotlib_is_a_one_line_error(tmp_path, command):
    """matplotlib is the `plot` extra: --plot without it fails at once (before any work), exit 2."""
    code = ("import sys; sys.modules['matplotlib'] = None  # as if not installed\n"
            "from companion.cli import main; sys.exit(main(sys.argv[1:]))")
    result = subprocess.run([sys.executable, "-c", code, *command, "--plot", str(tmp_path / "p.png")],
                            capture_output=True, text=True, timeout=60, cwd=tmp_path, check=False)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        "companion: error: --plot: needs matplotlib, which is not installed "
        "(pip install 'adaptive-allocation-companion[plot]')"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.timeout(60)
def test_simulate_without_matplotlib_still_works(tmp_path):
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from companion.cli import main; sys.exit(main(sys.argv[1:]))")
    result = subprocess.run([sys.executable, "-c", code, "simulate", "paper", "--json"], capture_output=True,
                            text=True, timeout=60, cwd=tmp_path, check=False)
    assert result.returncode == 0, result.stderr
    assert_allclose(json.loads(result.stdout)["final_error_rad_s"], 2.357e-4, rtol=1e-2)


@pytest.mark.timeout(120)
def test_design_json_has_the_generalised_design(companion):
    result = companion("design", "hex_x", "--rate-hz", "400", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    M, M_T = np.array(data["M"]), np.array(data["M_T"])
    assert M_T.shape == (4, 6)
    assert_allclose(M_T[:3], np.array(data["moment_scale"])[:, None] * M, rtol=1e-15)
    # s T* = sqrt(m*_T / 2): the thrust entry weighs as much in the bound as the moments.
    assert_allclose((data["thrust_scale_per_N"] * data["thrust_star_N"]) ** 2, data["m_star_T"] / 2, rtol=1e-12)
    assert_allclose(data["thrust_N"], 1.5 * 9.80665, rtol=1e-15)
    lam = np.linalg.eigvalsh(M_T[:3] @ M_T[:3].T).max()
    assert_allclose(data["eta0_max_T"], 2.0 / (lam * data["m_star_T"]), rtol=1e-12)


@pytest.mark.timeout(120)
def test_simulate_json_reports_effectiveness_and_tilt(companion, tmp_path):
    path = tmp_path / "hover.yaml"
    path.write_text("vehicle: paper_hexacopter\nmodel: rigid_body\nrate_hz: 100\nduration_s: 15\n"
                    "reference_model: {continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]}\n"
                    "reference: {type: constant, value_deg_s: [0, 0, 0]}\n"
                    "faults: [{time_s: 2.0, motor: 5, effectiveness: 0.7}]\n"
                    "allocation: {allocator: adaptive, axes: moments_and_thrust}\nadaptation: {eta0: auto}\n")
    result = companion("simulate", str(path), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["axes"] == "moments_and_thrust" and summary["allocator"] == "adaptive"
    assert np.array(summary["theta_hat"]).shape == (6, 4)
    estimate = np.array(summary["effectiveness_estimate"])
    assert estimate.shape == (6,) and int(np.argmin(estimate)) == 4
    # The rigid body's default controller (INDI, adaptive, filtered law): measured EFF within 0.046 of the truth
    # (the failed motor 5 reads 0.746 after 13 s), tilt 0.338 deg.
    assert_allclose(estimate, [1, 1, 1, 1, 0.7, 1], atol=0.05)
    assert 0.0 < summary["max_tilt_deg"] < 0.5
    # The linear model has no attitude: no max_tilt_deg, but EFF_i are reported for every run.
    linear = json.loads(companion("simulate", "paper", "--json").stdout)
    assert "max_tilt_deg" not in linear and len(linear["effectiveness_estimate"]) == 6
