"""sitl-stub --autopilot ardupilot: option errors are one line and exit 2; the scenario's environment is flown."""

import json

import pytest
import yaml

from mixers.fields import load_yaml_mapping
from mixers.scenario import resolve_scenario_path


@pytest.mark.parametrize(("args", "message"), [
    ([], "--scripts-dir DIR is required with --autopilot ardupilot"),
    (["--scripts-dir", "/nonexistent/dir"], "--scripts-dir /nonexistent/dir: not a directory"),
    (["--oracle", "--lockstep"], "--lockstep is not supported with --autopilot ardupilot"),
    (["--oracle", "--param", "ATC_RAT_RLL_Q=1"], "expected NAME=VALUE with NAME one of ATC_RAT_RLL_P"),
    (["--oracle", "--param", "ATC_RAT_RLL_P=abc"], "ATC_RAT_RLL_P: expected a number, found 'abc'"),
    (["--oracle", "--speedup", "0"], "expected a number in (0, 100], found '0'"),
])
def test_bad_options(run_cli, args, message):
    result = run_cli("sitl-stub", "--autopilot", "ardupilot", "--scenario", "ardupilot_hex_fault", *args, timeout=60)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr


def test_empty_scripts_dir_is_refused(run_cli, tmp_path):
    result = run_cli("sitl-stub", "--autopilot", "ardupilot", "--scenario", "ardupilot_hex_fault",
                     "--scripts-dir", str(tmp_path), timeout=60)
    assert result.returncode == 2 and "no *.lua script in it" in result.stderr


def test_oracle_run_for_a_short_while_prints_a_summary(run_cli):
    result = run_cli("sitl-stub", "--autopilot", "ardupilot", "--scenario", "ardupilot_hex_fault", "--oracle",
                     "--connect", "udpin://127.0.0.1:0", "--duration", "0.5", "--speedup", "5", timeout=60)
    assert result.returncode == 0, result.stderr
    summary = [line for line in result.stdout.splitlines() if line.startswith("sitl-stub: summary ")]
    assert len(summary) == 1 and '"oracle": true' in summary[0] and '"time_s": 0.5' in summary[0]


def summary_of(result) -> dict:
    (line,) = [line for line in result.stdout.splitlines() if line.startswith("sitl-stub: summary ")]
    return json.loads(line.removeprefix("sitl-stub: summary "))


def test_the_personality_flies_the_scenario_environment(run_cli, tmp_path):
    """The personality builds its 400 Hz plant itself: a zero-rate hover under outdoor_hover must show the
    turbulence-driven rate error (measured 0.106 rad/s RMS over 0.5 s, ArduCopter's soft stock gains) where calm
    shows none (3e-15), and a
    bad environment key is a one-line configuration error."""
    mapping = load_yaml_mapping(resolve_scenario_path("ardupilot_hex_fault"), "scenario")
    mapping["reference"] = {"type": "constant", "value_deg_s": [0, 0, 0]}
    rms = {}
    for environment in ("calm", "outdoor_hover"):
        path = tmp_path / f"{environment}.yaml"
        path.write_text(yaml.safe_dump({**mapping, "simulation": {"environment": environment, "seed": 2}}))
        result = run_cli("sitl-stub", "--autopilot", "ardupilot", "--scenario", str(path), "--oracle",
                         "--connect", "udpin://127.0.0.1:0", "--duration", "0.5", "--speedup", "5", timeout=60)
        assert result.returncode == 0, result.stderr
        rms[environment] = summary_of(result)["rms_before_fault_rad_s"]
    assert rms["calm"] < 1e-9 and 0.06 < rms["outdoor_hover"] < 0.2, rms
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({**mapping, "simulation": {"environment": "outdoor_hover", "gyro_cutoff_hz": 900}}))
    result = run_cli("sitl-stub", "--autopilot", "ardupilot", "--scenario", str(path), "--oracle", timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        f"sitl-stub: configuration error: scenario file '{path}': scenario.simulation.gyro_cutoff_hz: must be below "
        "half of physics_rate_hz (500 Hz), found 900.0"]
