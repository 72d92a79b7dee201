"""Every bad input: exit code 2, one line on stderr naming the file or key, no traceback.

The installed programs (``companion``, ``sitl-stub``) run as separate processes; each row
is one input from issue 11's list, with the text the line must contain.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mixers.scenario import resolve_scenario_path

PAPER = resolve_scenario_path("paper").read_text()
NOT_UTF8 = "scenario: paper\ncomment: caf\xe9\n".encode("latin-1")


def scenario_with(tmp_path: Path, name: str, **changes: str) -> str:
    text = PAPER
    for key, value in changes.items():
        text = "\n".join(f"{key}: {value}" if line.startswith(f"{key}:") else line for line in text.splitlines())
    path = tmp_path / f"{name}.yaml"
    path.write_text(text + "\n")
    return str(path)


def files(tmp_path: Path) -> dict[str, str]:
    """The bad files every case may refer to, by name."""
    not_utf8_config = tmp_path / "latin1-config.yaml"
    not_utf8_config.write_bytes(NOT_UTF8)
    not_utf8_scenario = tmp_path / "latin1-scenario.yaml"
    not_utf8_scenario.write_bytes(PAPER.encode() + b"# caf\xe9\n")
    shared_key = tmp_path / "shared.key"
    shared_key.write_bytes(bytes(32))
    shared_key.chmod(0o644)
    anyone = tmp_path / "anyone.yaml"
    anyone.write_text("scenario: paper\nautopilot: {system_id: null}\n")
    return {
        "not_utf8_config": str(not_utf8_config),
        "not_utf8_scenario": str(not_utf8_scenario),
        "huge_duration": scenario_with(tmp_path, "huge-duration", duration_s="1e12"),
        "huge_rate": scenario_with(tmp_path, "huge-rate", rate_hz="1e7"),
        "too_many_steps": scenario_with(tmp_path, "too-many-steps", rate_hz="1000", duration_s="1001"),
        "missing_dir": str(tmp_path / "no" / "such" / "dir" / "out"),
        "shared_key": str(shared_key),
        "missing_key": str(tmp_path / "missing.key"),
        "anyone": str(anyone),
    }


CASES = [
    # (program, arguments with {file} placeholders, text the one line must contain)
    ("companion", ["run", "--config", "{not_utf8_config}"], "latin1-config.yaml': not UTF-8 text"),
    ("companion", ["run", "--scenario", "{not_utf8_scenario}"], "latin1-scenario.yaml': not UTF-8 text"),
    ("companion", ["simulate", "{not_utf8_scenario}"], "latin1-scenario.yaml': not UTF-8 text"),
    ("companion", ["design", "{not_utf8_scenario}"], "latin1-scenario.yaml': not UTF-8 text"),
    ("sitl-stub", ["--scenario", "{not_utf8_scenario}"], "latin1-scenario.yaml': not UTF-8 text"),
    ("companion", ["replay", "x.tlog", "--config", "{not_utf8_config}"], "not UTF-8 text"),
    ("companion", ["simulate", "{huge_duration}"], "scenario.duration_s: 1000000000000.0 s at rate_hz 10"),
    ("sitl-stub", ["--scenario", "{huge_duration}"], "scenario.duration_s: 1000000000000.0 s"),
    ("companion", ["run", "--scenario", "{huge_duration}"], "more than the limit of 1,000,000"),
    ("companion", ["simulate", "{huge_rate}"], "scenario.rate_hz"),
    ("sitl-stub", ["--scenario", "{huge_rate}"], "scenario.rate_hz"),
    ("companion", ["simulate", "{too_many_steps}"], "1e+06 control steps, more than the limit"),
    ("companion", ["run", "--tlog", "{missing_dir}/run.tlog"], "tlog: directory"),
    ("companion", ["run", "--checkpoint", "{missing_dir}/theta.json"], "checkpoint.path: directory"),
    ("companion", ["run", "--summary-json", "{missing_dir}/s.json"], "--summary-json: directory"),
    ("companion", ["run", "--signing-key", "{shared_key}"], "readable or writable by other users"),
    ("companion", ["run", "--signing-key", "{missing_key}"], "missing.key': cannot read"),
    ("sitl-stub", ["--scenario", "paper", "--signing-key", "{shared_key}"], "readable or writable by other users"),
    ("companion", ["run", "--config", "{anyone}"], "autopilot.system_id: required unless signing"),
]


@pytest.mark.parametrize(("program", "arguments", "expected"), CASES,
                         ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES])
def test_bad_input_is_one_line_and_exit_2(run_cli, tmp_path: Path, program: str, arguments: list[str],
                                          expected: str) -> None:
    paths = files(tmp_path)
    args = [a.format(**paths) for a in arguments]
    result = run_cli(program, *args, "--connect", "udpin://127.0.0.1:0", timeout=60, cwd=tmp_path) \
        if program == "companion" and args[0] == "run" else run_cli(program, *args, timeout=60, cwd=tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert expected in lines[0]
    assert not os.path.exists(paths["missing_dir"])
