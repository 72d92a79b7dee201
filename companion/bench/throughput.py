"""Simulation throughput: simulated seconds per wall second.

One benchmark scenario (hex X, 250 Hz control and telemetry, 1 kHz physics for the rigid
body, a square-wave command on degraded motors, adaptive allocation at ``eta0: max``), run

- offline with ``model: linear`` and ``model: rigid_body`` (:func:`companion.simulation.simulate`);
- in lockstep over loopback UDP with ``model: rigid_body``: ``sitl-stub --lockstep`` and
  ``companion run`` as separate processes, one control period per command. The wall time
  is the span between the first and the last command in the companion's ``.tlog``, so
  process start-up and shutdown stay out of the figure;
- the same lockstep run answered by the bare echo instead of the companion
  (``rigid_body_lockstep_echo_x_realtime``): the stub against a peer that does no control
  work but sleeps in its event loop between datagrams. The stub and the companion both spin
  for the next datagram in lockstep (:mod:`mavio.transport`, "Answer polling"); the echo
  does not, so its pair keeps one wake-up per step and is no floor for the companion's pair.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path

import yaml

from mavio.tlog import read_tlog
from mixers.scenario import load_scenario

from ..simulation import simulate
from .processes import BenchError, listening_port, python_module, started, wait_for_line

_SET_ACTUATOR_CONTROL_TARGET = "SET_ACTUATOR_CONTROL_TARGET"


def scenario_mapping(model: str, duration_s: float) -> dict[str, object]:
    return {
        "vehicle": "hex_x",
        "model": model,
        "rate_hz": 250,
        "duration_s": duration_s,
        "reference_model": {"continuous_A": [[-5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, -2.0]]},
        "reference": {"type": "square", "amplitude_deg_s": [5, 5, 2], "frequency_hz": [0.1, 0.1, 0.1]},
        "effectiveness": [1, 0.8, 0.7, 0.9, 1, 0.9],
        "adaptation": {"enabled": True, "eta0": "max"},
        "simulation": {"physics_rate_hz": 1000},
    }


def write_scenario(folder: Path, model: str, duration_s: float) -> Path:
    path = folder / f"bench_{model}.yaml"
    path.write_text(yaml.safe_dump(scenario_mapping(model, duration_s)), encoding="utf-8")
    return path


def offline_x_realtime(scenario_path: Path) -> float:
    scenario = load_scenario(scenario_path)
    design = scenario.design()
    start = time.perf_counter()
    simulate(scenario, design=design)
    return scenario.duration_s / (time.perf_counter() - start)


def _lockstep_stub(scenario_path: Path, port: int, duration_s: float) -> list[str]:
    """``sitl-stub --lockstep`` sending to the answering process on ``port``."""
    return python_module("sitl_stub", "--scenario", str(scenario_path), "--connect", f"udpout://127.0.0.1:{port}",
                         "--lockstep", "--duration", str(duration_s + 1))


def lockstep_x_realtime(scenario_path: Path, tlog: Path) -> float:
    scenario = load_scenario(scenario_path)
    steps = scenario.step_count
    companion_cmd = python_module("companion", "run", "--scenario", str(scenario_path),
                                  "--connect", "udpin://127.0.0.1:0", "--tlog", str(tlog), "--max-steps", str(steps),
                                  "--duration", str(120.0 + scenario.duration_s))
    with started(companion_cmd) as (companion, stderr):
        port = listening_port(companion, "companion run", stderr)
        with started(_lockstep_stub(scenario_path, port, scenario.duration_s)):
            try:
                code = companion.wait(timeout=120.0 + scenario.duration_s)
            except subprocess.TimeoutExpired as exc:
                raise BenchError(f"companion run (lockstep) did not answer {steps} samples in time") from exc
    if code != 0:
        raise BenchError(f"companion run (lockstep) exited with code {code}")
    command_times_us = [t for t, msg in read_tlog(tlog) if msg.get_type() == _SET_ACTUATOR_CONTROL_TARGET]
    if len(command_times_us) != steps:
        raise BenchError(f"lockstep: {len(command_times_us)} commands in {tlog}, expected {steps}")
    wall_s = (command_times_us[-1] - command_times_us[0]) * 1e-6
    return (steps - 1) * scenario.period_s / wall_s


def lockstep_echo_x_realtime(scenario_path: Path) -> float:
    """The same lockstep run answered by the bare echo (no control work, no answer polling)."""
    scenario = load_scenario(scenario_path)
    steps = scenario.step_count
    echo_cmd = python_module("companion.bench.peers", "echo", "--report-after", str(steps),
                             "--duration", str(120.0 + scenario.duration_s))
    with started(echo_cmd) as (echo, stderr):
        port = listening_port(echo, "bare echo", stderr)
        with started(_lockstep_stub(scenario_path, port, scenario.duration_s)):
            report = json.loads(wait_for_line(echo, '"wall_s"', "bare echo (lockstep)", stderr))
    return (steps - 1) * scenario.period_s / report["wall_s"]


def run(quick: bool) -> dict[str, float]:
    duration_s = 20.0 if quick else 120.0
    with tempfile.TemporaryDirectory(prefix="companion-bench-") as name:
        folder = Path(name)
        rigid_body = write_scenario(folder, "rigid_body", duration_s)
        return {
            "linear_x_realtime": offline_x_realtime(write_scenario(folder, "linear", duration_s)),
            "rigid_body_x_realtime": offline_x_realtime(rigid_body),
            "rigid_body_lockstep_x_realtime": lockstep_x_realtime(rigid_body, folder / "lockstep.tlog"),
            "rigid_body_lockstep_echo_x_realtime": lockstep_echo_x_realtime(rigid_body),
        }
