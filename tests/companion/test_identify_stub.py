"""`companion identify` on tlogs the SITL stub records with a known fault, both hexacopters.

Each flight is the stub (`--lockstep --highres-imu`) and `companion run --tlog` as processes on
loopback, hovering with one motor at 0.65 from the start, gyro noise `simulation.gyro_noise_deg_s`
0.2 deg/s and accelerometer noise 0.05 m/s^2. The tlog holds the stub's HIGHRES_IMU and
ACTUATOR_OUTPUT_STATUS and the companion's SET_ACTUATOR_CONTROL_TARGET; identification gets no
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
TOLERANCE = 0.05  # the bound; measured errors 0.003 (paper_hexacopter motor 1) .. 0.016 (hex_x motor 1)


def _scenario(tmp_path: Path, frame: str, motor: int) -> Path:
    effectiveness = [1.0] * load_frame(frame).motor_count
    effectiveness[motor - 1] = FAULT
    mapping = {
        "vehicle": frame, "model": "rigid_body", "rate_hz": FRAMES[frame], "duration_s": DURATION_S,
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [0, 0, 0]},
        "effectiveness": effectiveness,
        "allocation": {"allocator": "adaptive", "axes": "moments_and_thrust"},
        "adaptation": {"enabled": True, "eta0": "auto", "R": 1.0},
        "simulation": {"gyro_noise_deg_s": 0.2, "accel_noise_m_s2": 0.05},
    }
    path = tmp_path / f"{frame}-motor{motor}.yaml"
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


def _check(data: dict, frame: str, motor: int) -> None:
    truth = [1.0] * load_frame(frame).motor_count
    truth[motor - 1] = FAULT
    errors = [abs(a - b) for a, b in zip(data["effectiveness"], truth, strict=True)]
    assert max(errors) < TOLERANCE, (frame, motor, data["effectiveness"])
    assert data["weakest_motor"] == motor
    # Outputs at every sample (the companion's commands): all but the take-off edge and the burn-in.
    assert data["samples_used"] > 0.9 * DURATION_S * FRAMES[frame]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("frame", sorted(FRAMES))
def test_one_motor_within_0_05(run_cli, tmp_path, frame):
    tlog = tmp_path / "flight.tlog"
    fly(_scenario(tmp_path, frame, 1), tlog)
    _check(_identify(run_cli, tlog, frame), frame, 1)


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("frame", sorted(FRAMES))
def test_every_motor_within_0_05(run_cli, tmp_path, frame):
    for motor in range(1, load_frame(frame).motor_count + 1):
        tlog = tmp_path / f"motor{motor}.tlog"
        fly(_scenario(tmp_path, frame, motor), tlog)
        _check(_identify(run_cli, tlog, frame), frame, motor)
