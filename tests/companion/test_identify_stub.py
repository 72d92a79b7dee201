"""`companion identify` on tlogs the SITL stub records with a known fault, both hexacopters.

Each flight is the stub (`--lockstep --highres-imu`) and `companion run --tlog` as processes on
loopback, hovering with one motor at 0.65 from the start, in one of two noise profiles (`NOISE`):
white gyro noise `simulation.gyro_noise_deg_s` 0.2 deg/s with accelerometer noise 0.05 m/s^2, or
the `outdoor_hover` environment (issue 14, docs/environment.md: vibration, turbulence, the 40 Hz gyro
low-pass, jitter; its accelerometer noise is the profile's, none). The tlog holds the stub's HIGHRES_IMU
and ACTUATOR_OUTPUT_STATUS and the companion's SET_ACTUATOR_CONTROL_TARGET; identification gets no
other knowledge of the fault.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mixers.geometry import load_frame

FAULT = 0.65
FRAMES = {"paper_hexacopter": 100, "hex_x": 400}
DURATION_S = 30.0
TOLERANCE = 0.05  # the bound; measured errors per case in docs/identify.md ("Measured on SITL-stub tlogs")
NOISE = {
    # Measured max error over motors: paper_hexacopter 0.003 (weak motor 0.653), hex_x 0.015-0.016 (0.665-0.666).
    "white": {"gyro_noise_deg_s": 0.2, "accel_noise_m_s2": 0.05},
    # Measured max error over motors, with the motor lag modelled (companion/identify/estimator.py, speed_squared)
    # and steps with an output at a bound kept: paper_hexacopter 0.015-0.031 (weak motor 0.634-0.681), hex_x
    # 0.013-0.020 (0.662-0.670); all named. Without the lag model paper_hexacopter read 0.70-0.75 for the weak
    # motor and 0.88-1.00 for the others; with the steps at a bound dropped, motor 6 read 0.707 (error 0.057).
    "outdoor_hover": {"environment": "outdoor_hover"},
}
# Learnt steps of the flight's 30 s at least this fraction: all but the take-off edge and the burn-in
# (measured 2900 of 3000 on paper_hexacopter, 11600 of 12000 on hex_x, in both profiles).
MIN_SAMPLES = 0.9


def _scenario(tmp_path: Path, frame: str, motor: int, noise: str = "white") -> Path:
    effectiveness = [1.0] * load_frame(frame).motor_count
    effectiveness[motor - 1] = FAULT
    mapping = {
        "vehicle": frame, "model": "rigid_body", "rate_hz": FRAMES[frame], "duration_s": DURATION_S,
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [0, 0, 0]},
        "effectiveness": effectiveness,
        "allocation": {"allocator": "adaptive", "axes": "moments_and_thrust"},
        "adaptation": {"enabled": True, "eta0": "auto", "R": 1.0},
        "simulation": dict(NOISE[noise]),
    }
    path = tmp_path / f"{frame}-{noise}-motor{motor}.yaml"
    path.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    return path


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


def fly(scenario: Path, tlog: Path) -> None:
    """One lockstep flight of ``scenario``, every packet in and out recorded to ``tlog``."""
    steps = round(DURATION_S * yaml.safe_load(scenario.read_text())["rate_hz"])
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    companion = subprocess.Popen([sys.executable, "-m", "companion", "run", "--scenario", str(scenario),
                                  "--connect", "udpin://127.0.0.1:0", "--tlog", str(tlog), "--max-steps", str(steps)],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    stub = None
    try:
        deadline = time.monotonic() + 30.0
        assert companion.stdout is not None
        line = ""
        while "listening on " not in line:
            line = companion.stdout.readline()
            assert line and time.monotonic() < deadline, "companion did not report its address"
        port = line.strip().rsplit(":", 1)[1]
        stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--scenario", str(scenario), "--connect",
                                 f"udpout://127.0.0.1:{port}", "--lockstep", "--highres-imu",
                                 "--duration", repr(DURATION_S + 1.0)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        assert companion.wait(timeout=120) == 0
    finally:
        if stub is not None:
            _stop(stub)
        _stop(companion)
        if companion.stdout is not None:
            companion.stdout.close()


def _identify(run_cli, tlog: Path, frame: str) -> dict:
    result = run_cli("companion", "identify", str(tlog), "--frame", frame, "--json", timeout=180)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def _check(data: dict, frame: str, motor: int, noise: str) -> None:
    truth = [1.0] * load_frame(frame).motor_count
    truth[motor - 1] = FAULT
    errors = [abs(a - b) for a, b in zip(data["effectiveness"], truth, strict=True)]
    assert max(errors) < TOLERANCE, (frame, noise, motor, data["effectiveness"])
    assert data["weakest_motor"] == motor
    assert data["samples_used"] > MIN_SAMPLES * DURATION_S * FRAMES[frame]


def _case(frame: str, noise: str, motor: int):
    return pytest.param(frame, noise, motor, id=f"{frame}-{noise}-motor{motor}")


def _fly_and_check(run_cli, tmp_path: Path, frame: str, noise: str, motor: int) -> None:
    tlog = tmp_path / "flight.tlog"
    fly(_scenario(tmp_path, frame, motor, noise), tlog)
    _check(_identify(run_cli, tlog, frame), frame, motor, noise)


# Quick set: motor 1 on both frames with white noise, and paper_hexacopter in outdoor_hover (about 15 s;
# hex_x's 12000 lockstep steps take about 25 s, so it is in the slow set only).
QUICK = {("hex_x", "white", 1), ("paper_hexacopter", "white", 1), ("paper_hexacopter", "outdoor_hover", 1)}


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("frame", "noise", "motor"), [_case(*case) for case in sorted(QUICK)])
def test_one_motor_within_0_05(run_cli, tmp_path, frame, noise, motor):
    _fly_and_check(run_cli, tmp_path, frame, noise, motor)


# Slow set: every motor of both frames in the noise profile, outdoor_hover (the quick set's case
# not again). White noise on every motor was measured once (docs/identify.md: within 0.003 on
# paper_hexacopter, 0.015-0.016 on hex_x) and is not flown on every run: 12 more lockstep flights, 150 s.
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("frame", "noise", "motor"), [
    _case(frame, "outdoor_hover", motor) for frame in sorted(FRAMES)
    for motor in range(1, load_frame(frame).motor_count + 1) if (frame, "outdoor_hover", motor) not in QUICK])
def test_every_motor_within_0_05(run_cli, tmp_path, frame, noise, motor):
    _fly_and_check(run_cli, tmp_path, frame, noise, motor)
