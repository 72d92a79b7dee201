"""Every script in examples/ runs as a user would run it and prints what its docstring promises."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str, cwd: Path) -> str:
    result = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                            timeout=90, cwd=cwd, stdin=subprocess.DEVNULL, check=False)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    return result.stdout


def test_every_example_has_a_test():
    tested = {"open_link.py", "run_loop.py", "custom_output.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


@pytest.mark.timeout(120)
def test_open_link_reads_the_vehicle(tmp_path):
    out = run_example("open_link.py", cwd=tmp_path)
    assert re.search(r"^HEARTBEAT from 1/1: type 13$", out, re.M), out  # MAV_TYPE_HEXAROTOR
    # The stub starts at rest: the paper scenario's rates are zero until commands arrive.
    assert out.count("ATTITUDE t=") == 5 and "rates [0.0000, 0.0000, 0.0000]" in out
    assert out.rstrip().endswith("bad packets: 0")


@pytest.mark.timeout(120)
def test_run_loop_flies_the_stub(tmp_path):
    out = run_example("run_loop.py", cwd=tmp_path)
    assert "eta0 bound (19) for this scenario: 8.349e+05" in out
    match = re.search(r"autopilot \(1, 1\), (\d+) commands, \|\|x - x_r\|\| = (\S+) rad/s", out)
    assert match, out
    assert int(match.group(1)) == 100
    # After 10 s of the paper scenario the error is still settling: measured 4.394e-3 rad/s
    # (the lockstep stub reproduces the offline run to float32 rounding); 1 % margin.
    assert float(match.group(2)) == pytest.approx(4.394e-3, rel=1e-2)


@pytest.mark.timeout(120)
def test_custom_output_implements_the_protocol_and_flies(tmp_path):
    """examples/custom_output.py: an output of its own (pulse widths in SERVO_OUTPUT_RAW), registered in
    OUTPUTS and flown by the service's loop (mypy checks it against the protocol: examples/ is typed)."""
    path = tmp_path / "commands.jsonl"
    run_example("custom_output.py", str(path), cwd=tmp_path)
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(rows) == 2000  # square_fault: 200 s at 10 Hz, every sample answered
    assert [row["t_s"] for row in rows[:3]] == [0.0, 0.1, 0.2]
    assert all(len(row["motors"]) == 6 and all(0.0 <= c <= 1.0 for c in row["motors"]) for row in rows)
    assert all(row["pwm_us"] == [round(1000 + 1000 * c) for c in row["motors"]] for row in rows)
    assert rows[0]["error_rad_s"] == 0.0  # the first sample starts the reference model at x
    # The adaptive allocation behind whole-microsecond pulses: measured 0.0089 rad/s at the end.
    assert rows[-1]["error_rad_s"] < 0.02
