"""``companion demo``: the whole loop on loopback, stub and companion as separate processes.

The SITL stub runs in lockstep (one control period per actuator command) and
sends its telemetry over a real UDP socket to ``companion run``, which answers
every sample; the result has the same keys and trajectory columns as
``companion simulate``, plus ``tlog``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mixers.scenario import load_scenario, resolve_scenario_path

from .trajectory import plotting_available

DEFAULT_OUTPUT_DIR = Path("companion-demo")
_START_TIMEOUT_S = 30.0


class DemoError(RuntimeError):
    """A demo process failed to start or to finish."""


def _wait_for_address(process: subprocess.Popen, deadline: float) -> str:
    assert process.stdout is not None
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            raise DemoError(f"companion exited before listening (exit code {process.wait(timeout=5)})")
        if "listening on " in line:
            return line.strip().split("listening on ", 1)[1]
    raise DemoError(f"companion did not report its address within {_START_TIMEOUT_S:.0f} s")


def _stop(process: subprocess.Popen, timeout_s: float = 10.0) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            return process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
    return process.wait(timeout=timeout_s)


def run_demo(scenario_name: str, *, trajectory: Path | None, plot: Path | None, tlog: Path | None,
             log_level: str = "WARNING") -> dict[str, object]:
    """Fly ``scenario_name`` with the stub in lockstep; returns the companion's summary.

    Without ``plot`` the plot goes to ``companion-demo/demo.png`` when matplotlib (the ``plot``
    extra) is installed, and is left out otherwise (``summary["plot"]`` is then None).
    """
    scenario_path = resolve_scenario_path(scenario_name).resolve()
    scenario = load_scenario(scenario_path)
    outputs = DEFAULT_OUTPUT_DIR
    default_plot = plot is None and plotting_available()
    if tlog is None or default_plot:
        outputs.mkdir(exist_ok=True)
    tlog = tlog or outputs / "demo.tlog"
    if default_plot:
        plot = outputs / "demo.png"
    summary_path = outputs / "summary.json" if outputs.is_dir() else Path(f"{tlog}.summary.json")
    steps = scenario.step_count
    timeout_s = 120.0 + 0.01 * steps
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    companion_cmd = [sys.executable, "-m", "companion", "--log-level", log_level, "run",
                     "--scenario", str(scenario_path), "--connect", "udpin://127.0.0.1:0", "--tlog", str(tlog),
                     "--summary-json", str(summary_path), "--max-steps", str(steps)]
    if plot is not None:
        companion_cmd += ["--plot", str(plot)]
    if trajectory is not None:
        companion_cmd += ["--trajectory", str(trajectory)]
    if tlog.exists():
        tlog.unlink()  # the log of this run only (TlogWriter appends)
    companion = subprocess.Popen(companion_cmd, stdout=subprocess.PIPE, text=True, env=env)
    stub = None
    try:
        address = _wait_for_address(companion, time.monotonic() + _START_TIMEOUT_S)
        port = address.rsplit(":", 1)[1]
        stub_cmd = [sys.executable, "-m", "sitl_stub", "--log-level", log_level, "--scenario", str(scenario_path),
                    "--connect", f"udpout://127.0.0.1:{port}", "--lockstep",
                    "--duration", repr(scenario.duration_s + 1.0)]
        stub = subprocess.Popen(stub_cmd, stdout=subprocess.DEVNULL, env=env)
        try:
            code = companion.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise DemoError(f"companion did not finish {steps} steps within {timeout_s:.0f} s") from exc
        if code != 0:
            raise DemoError(f"companion exited with code {code}")
    finally:
        if stub is not None:
            _stop(stub)
        _stop(companion)
        if companion.stdout is not None:
            companion.stdout.close()
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DemoError(f"companion summary {summary_path} missing or unreadable: {exc}") from exc
    summary["plot"] = str(plot) if plot is not None else None
    if trajectory is not None:
        summary["trajectory"] = str(trajectory)
    if summary.get("steps") != steps:
        raise DemoError(f"companion answered {summary.get('steps')} of {steps} samples")
    return summary

