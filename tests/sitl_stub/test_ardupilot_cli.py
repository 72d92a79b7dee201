"""sitl-stub --autopilot ardupilot: option errors are one line and exit 2."""

import pytest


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
