"""Service configuration and theta_hat checkpoints."""

import json
import math

import numpy as np
import pytest

from companion.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from companion.config import ServiceConfig, config_from_mapping, load_config
from mixers.errors import ConfigError
from mixers.geometry import effectiveness_matrix, load_frame


def test_defaults():
    config = config_from_mapping({})
    assert config == ServiceConfig()
    assert config.component_id == 191 and config.connect == "udpin://0.0.0.0:14540"
    assert math.isclose(config.max_command_rate_rad_s, math.radians(30))


def test_full_config_with_relative_paths(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(
        "scenario: paper\nconnect: serial:///dev/ttyS1?baud=921600\ntelemetry: highres_imu\n"
        "autopilot: {system_id: 2, component_id: 1}\nsafety: {stale_after_periods: 3, max_plausible_rate_deg_s: 1000,"
        " theta_bound: 1.0e5}\ncheckpoint: {path: theta.json, interval_s: 2}\ntlog: logs/flight.tlog\n"
        "health_rate_hz: 5\nlog_level: DEBUG\n")
    config = load_config(path)
    assert config.checkpoint.path == tmp_path / "theta.json"
    assert config.tlog == tmp_path / "logs" / "flight.tlog"
    assert config.autopilot.system_id == 2 and config.telemetry == "highres_imu"
    assert math.isclose(config.safety.max_plausible_rate_rad_s, math.radians(1000))


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"conect": "udpin://0.0.0.0:1"}, "config: unknown key 'conect'"),
        ({"connect": "udp://x:1"}, "config.connect: connection URL 'udp://x:1': unknown scheme 'udp'"),
        ({"component_id": 300}, r"config.component_id: must be <= 255, found 300"),
        ({"telemetry": "imu"}, "config.telemetry: 'imu' is not one of attitude, highres_imu"),
        ({"safety": {"stale_after_periods": 0.5}}, r"config.safety.stale_after_periods: must be >= 1.0, found 0.5"),
        ({"safety": {"stale": 3}}, "config.safety: unknown key 'stale'"),
        ({"checkpoint": {"path": 5}}, "config.checkpoint.path: expected a file path, found 5"),
        ({"health_rate_hz": -1}, r"config.health_rate_hz: must be >= 0.0, found -1.0"),
        ({"safety": {"rate_mismatch": "ignore"}},
         "config.safety.rate_mismatch: 'ignore' is not one of redesign, refuse"),
        ({"sample_rate_hz": 0}, r"config.sample_rate_hz: must be > 0, found 0"),
        ({"reference_source": "joystick"}, "config.reference_source: 'joystick' is not one of scenario, mavlink"),
    ],
)
def test_config_errors_name_the_key(mapping, message):
    with pytest.raises(ConfigError, match=message):
        config_from_mapping(mapping)


@pytest.fixture
def paper_M():
    return effectiveness_matrix(load_frame("paper_hexacopter"))


def test_checkpoint_round_trip_is_exact(tmp_path, paper_M):
    theta = np.random.default_rng(3).normal(size=(6, 3)) * 100
    path = tmp_path / "theta.json"
    save_checkpoint(path, theta, frame_name="paper_hexacopter", M=paper_M, steps=10)
    assert np.array_equal(load_checkpoint(path, frame_name="paper_hexacopter", M=paper_M), theta)
    assert [p.name for p in tmp_path.iterdir()] == ["theta.json"], "no temporary file left"


def test_checkpoint_errors(tmp_path, paper_M):
    path = tmp_path / "theta.json"
    save_checkpoint(path, np.zeros((6, 3)), frame_name="paper_hexacopter", M=paper_M, steps=1)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(path, frame_name="paper_hexacopter", M=paper_M)
    path.write_text(text)
    hex_M = effectiveness_matrix(load_frame("hex_x"))
    with pytest.raises(CheckpointError, match=r"learnt on frame 'paper_hexacopter'.*this vehicle is 'hex_x'"):
        load_checkpoint(path, frame_name="hex_x", M=hex_M)
    data = json.loads(text)
    data["theta_hat"] = [[1.0, 2.0]]
    path.write_text(json.dumps(data))
    with pytest.raises(CheckpointError, match="finite 6 x 3 matrix"):
        load_checkpoint(path, frame_name="paper_hexacopter", M=paper_M)
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(tmp_path / "missing.json", frame_name="paper_hexacopter", M=paper_M)


def test_checkpoint_of_the_thrust_form_is_l_x_4_and_not_mixed_with_the_papers(tmp_path, paper_M):
    from mixers.scenario import load_scenario

    scenario = load_scenario("hover_motor_fault")
    controller = scenario.controller(scenario.design())
    M_T = controller.inputs.M_v
    theta = np.arange(24, dtype=float).reshape(6, 4) / 7.0
    path = tmp_path / "thrust.json"
    save_checkpoint(path, theta, frame_name="paper_hexacopter", M=M_T, steps=3)
    restored = load_checkpoint(path, frame_name="paper_hexacopter", M=M_T)
    assert np.array_equal(restored, theta)
    controller.allocator.restore(restored)
    assert np.array_equal(controller.theta_hat, theta)
    # A checkpoint of the moments form (6 x 3, fingerprint of M) is refused by the thrust form and back.
    with pytest.raises(CheckpointError, match="learnt on frame 'paper_hexacopter'"):
        load_checkpoint(path, frame_name="paper_hexacopter", M=paper_M)
