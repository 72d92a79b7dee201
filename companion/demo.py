"""``companion demo``: the whole loop on loopback, stub and companion as separate processes.

``--autopilot px4`` (default): the SITL stub runs in lockstep (one control period
per actuator command) and sends its telemetry over a real UDP socket to
``companion run``, which answers every sample; the result has the same keys and
trajectory columns as ``companion simulate``, plus ``tlog``.

``--autopilot ardupilot``: three runs of ``sitl-stub --autopilot ardupilot`` (the
ArduPilot personality, executing the installed Lua bridge) against
``companion run --output ardupilot-lua``: ``adapted`` (the companion sends its
tables), ``nominal`` (the companion runs with adaptation disabled and sends
nothing: the script keeps the nominal table) and ``oracle`` (the personality
mixes with the table of the true effectiveness). Each reports the personality's
RMS rate error before and after the scenario's first fault; ``gap_closed`` is
``(nominal - adapted) / (nominal - oracle)`` after the fault.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from mavio.tlog import read_tlog
from mixers.errors import ConfigError
from mixers.fields import load_yaml_mapping
from mixers.scenario import load_scenario, resolve_scenario_path

from .atomic import write_atomic
from .bridge.ardupilot.install import install_script
from .config import ServiceConfig
from .loop import check_known_sample_rate
from .outputs.ardupilot_lua import SAMPLE_NAME, TABLE_NAME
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



# --- companion demo --autopilot ardupilot -------------------------------------------------------

DEFAULT_ARDUPILOT_SCENARIO = "ardupilot_hex_fault"
#: The three runs: (name, companion adapts and sends tables, stub mixes with the oracle table).
ARDUPILOT_RUNS = (("adapted", True, False), ("nominal", False, False), ("oracle", False, True))
_STUB_SUMMARY = "sitl-stub: summary "


def _scenario_without_adaptation(scenario_path: Path, folder: Path) -> Path:
    """A copy of the scenario with ``adaptation.enabled: false`` (the companion then sends nothing)."""
    mapping = load_yaml_mapping(scenario_path, "scenario")
    vehicle = mapping.get("vehicle")
    if isinstance(vehicle, str) and vehicle.endswith((".yaml", ".yml")) and not Path(vehicle).is_absolute():
        mapping["vehicle"] = str((scenario_path.parent / vehicle).resolve())
    mapping["adaptation"] = {**mapping.get("adaptation", {}), "enabled": False}
    path = folder / f"{scenario_path.stem}-not-sending.yaml"
    write_atomic(path, yaml.safe_dump(mapping, sort_keys=False))
    return path


def _stub_summary(stdout: str) -> dict[str, object]:
    for line in stdout.splitlines():
        if line.startswith(_STUB_SUMMARY):
            return json.loads(line[len(_STUB_SUMMARY):])
    raise DemoError("the ArduPilot personality ended without its summary line")


def _ardupilot_run(*, scenario_path: Path, companion_scenario: Path, scripts: Path, tlog: Path, oracle: bool,
                   speedup: float, duration_s: float, log_level: str) -> dict[str, object]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if tlog.exists():
        tlog.unlink()  # the log of this run only (TlogWriter appends)
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "--log-level", log_level, "run", "--output", "ardupilot-lua",
         "--scenario", str(companion_scenario), "--connect", "udpin://127.0.0.1:0", "--tlog", str(tlog)],
        stdout=subprocess.PIPE, text=True, env=env)
    stub = None
    try:
        port = _wait_for_address(companion, time.monotonic() + _START_TIMEOUT_S).rsplit(":", 1)[1]
        stub_cmd = [sys.executable, "-m", "sitl_stub", "--log-level", log_level, "--autopilot", "ardupilot",
                    "--scenario", str(scenario_path), "--connect", f"udpout://127.0.0.1:{port}",
                    "--scripts-dir", str(scripts), "--speedup", repr(speedup), "--duration", repr(duration_s)]
        if oracle:
            stub_cmd.append("--oracle")
        stub = subprocess.Popen(stub_cmd, stdout=subprocess.PIPE, text=True, env=env)
        timeout_s = _START_TIMEOUT_S + 3.0 * duration_s / speedup
        try:
            stdout, _ = stub.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise DemoError(f"the ArduPilot personality did not fly {duration_s:g} s within {timeout_s:.0f} s") from exc
        if stub.returncode != 0:
            raise DemoError(f"the ArduPilot personality exited with code {stub.returncode}")
        result = _stub_summary(stdout)
    finally:
        if stub is not None:
            _stop(stub)
        code = _stop(companion)
        if companion.stdout is not None:
            companion.stdout.close()
    if code != 0:
        raise DemoError(f"companion exited with code {code}")
    samples, tables = _samples_and_tables(tlog)
    return {"rms_before_fault_rad_s": result["rms_before_fault_rad_s"],
            "rms_after_fault_rad_s": result["rms_after_fault_rad_s"],
            "samples": samples, "tables_sent": tables, "factor_loads": result.get("factor_loads"), "tlog": str(tlog)}


def _samples_and_tables(tlog: Path) -> tuple[int, int]:
    """AAC_SAMP samples the companion received and AAC_MIX tables it sent, as its tlog recorded them."""
    ours = ServiceConfig().component_id
    samples = tables = 0
    for _, msg in read_tlog(tlog):
        if msg.get_type() != "DEBUG_FLOAT_ARRAY":
            continue
        if msg.get_srcComponent() == ours:
            tables += msg.name == TABLE_NAME
        else:
            samples += msg.name == SAMPLE_NAME
    return samples, tables


def run_ardupilot_demo(scenario_name: str, *, tlog: Path | None, speedup: float = 1.0,
                       log_level: str = "WARNING") -> dict[str, Any]:
    """Fly ``scenario_name`` three times with the stub's ArduPilot personality (module docstring).

    Returns ``{"adapted": {...}, "nominal": {...}, "oracle": {...}, "gap_closed": ...}``; each run
    has ``rms_before_fault_rad_s`` and ``rms_after_fault_rad_s`` (the personality's RMS of the
    rate-error norm before and after the scenario's first fault) and its tlog.
    """
    scenario_path = resolve_scenario_path(scenario_name).resolve()
    scenario = load_scenario(scenario_path)
    if not scenario.faults:
        raise ConfigError(f"scenario '{scenario_name}': the ArduPilot demo compares before and after a fault; "
                          f"it has no faults")
    check_known_sample_rate(ServiceConfig(output="ardupilot-lua"), scenario)  # before three runs, not in each
    outputs = DEFAULT_OUTPUT_DIR if tlog is None else tlog.parent
    outputs.mkdir(parents=True, exist_ok=True)
    tlog = tlog or outputs / "ardupilot.tlog"
    scripts = outputs / "ardupilot-scripts"
    scripts.mkdir(exist_ok=True)
    install_script(scripts, scenario.frame)
    not_sending = _scenario_without_adaptation(scenario_path, outputs)
    result: dict[str, Any] = {"scenario": scenario.name, "first_fault_s": min(f.time_s for f in scenario.faults),
                                 "speedup": speedup}
    for name, adapts, oracle in ARDUPILOT_RUNS:
        run_tlog = tlog if name == "adapted" else tlog.with_name(f"{tlog.stem}-{name}{tlog.suffix}")
        result[name] = _ardupilot_run(scenario_path=scenario_path,
                                      companion_scenario=scenario_path if adapts else not_sending, scripts=scripts,
                                      tlog=run_tlog, oracle=oracle, speedup=speedup, duration_s=scenario.duration_s,
                                      log_level=log_level)
    after = {name: result[name]["rms_after_fault_rad_s"] for name, _, _ in ARDUPILOT_RUNS}
    gap = after["nominal"] - after["oracle"]
    result["gap_closed"] = (after["nominal"] - after["adapted"]) / gap if gap != 0.0 else None
    return result
