"""companion.replay on logs written here, in-process (the end-to-end replays are in test_e2e.py)."""

from __future__ import annotations

import json

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.cli import main
from companion.config import ServiceConfig
from companion.loop import STREAM_END_TEXT, build_loop
from companion.outputs.base import scenario_text
from companion.replay import recorded_output, recorded_scenario, replay_log
from mavio.statustext import CHUNK_BYTES, StatustextEncoder
from mavio.tlog import TlogWriter
from mixers.scenario import load_scenario, resolve_scenario_path

SAMPLES = 40


def write_faithful_log(path, statustext: str | None, *, at_sample: int = SAMPLES // 2, scenario_name: str = "paper",
                       named: str | None = None) -> int:
    """What the service records: the autopilot's packets in, the loop's commands out, and one
    STATUSTEXT of the companion's half-way (``named``: the scenario text first, as the service sends
    it); returns the number of commands written."""
    scenario = load_scenario(scenario_name)
    companion = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    loop, _ = build_loop(ServiceConfig(), scenario, companion)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    statustexts = StatustextEncoder(mavlink)
    commands = 0
    period_us = round(scenario.period_s * 1e6)
    with TlogWriter(path) as tlog:

        def receive(msg, time_us):
            packet = msg.pack(vehicle)
            tlog.write(packet, time_us)
            return loop.handle(vehicle.decode(bytearray(packet)), time_us * 1e-6)

        def send(msg, time_us):
            tlog.write(msg.pack(companion), time_us)

        if named is not None:
            for chunk in statustexts.messages(mavlink.MAV_SEVERITY_INFO, named):
                send(chunk, 0)
        receive(vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0), 0)
        for k in range(SAMPLES):
            t_us = (k + 1) * period_us
            if statustext is not None and k == at_sample:
                for chunk in statustexts.messages(mavlink.MAV_SEVERITY_INFO, statustext):
                    send(chunk, t_us - 1)
            (command,) = receive(vehicle.attitude_encode(t_us // 1000, 0, 0, 0, 0.01, -0.02, 0.005), t_us)
            send(command, t_us)
            commands += 1
    return commands


@pytest.mark.parametrize("length", [2 * CHUNK_BYTES, CHUNK_BYTES, 2 * CHUNK_BYTES + 1, 3 * CHUNK_BYTES])
def test_replay_compares_past_a_statustext_ending_in_an_empty_chunk(tmp_path, length):
    # A text of a multiple of 50 bytes ends with an empty chunk; "" is a prefix of every
    # string, so a prefix test took it for the end-of-stream marker and stopped comparing.
    path = tmp_path / "faithful.tlog"
    commands = write_faithful_log(path, "x" * length)
    report = replay_log(path, ServiceConfig(), load_scenario("paper"))
    assert (report.commands_compared, report.mismatches) == (commands, 0), report.first_mismatches


def test_replay_ignores_what_was_recorded_after_the_stream_end(tmp_path):
    path = tmp_path / "ended.tlog"
    commands = write_faithful_log(path, STREAM_END_TEXT, at_sample=30)
    report = replay_log(path, ServiceConfig(), load_scenario("paper"))
    # Samples after the marker were recorded, answered here (the writer does not stop), but
    # replay must not feed them: the 30 commands before it are compared, the rest reported.
    assert report.commands_compared == 30
    assert report.mismatches == commands - 30


def test_the_scenario_text_names_a_shipped_scenario_by_name_and_a_file_by_its_path(tmp_path):
    assert scenario_text("sine") == "companion: scenario sine"
    assert scenario_text(resolve_scenario_path("sine")) == "companion: scenario sine"
    copy = tmp_path / "sine.yaml"  # the same name, not the shipped file
    copy.write_text(resolve_scenario_path("sine").read_text())
    assert scenario_text(copy) == f"companion: scenario {copy.resolve()}"


def test_replay_flies_the_scenario_the_log_names(tmp_path, capsys):
    """A log of `sine` (not the config's default `paper`) replays without --scenario; the name may span
    STATUSTEXT chunks (a path)."""
    scenario_file = tmp_path / ("a-scenario-file-whose-path-is-longer-than-one-chunk" * 2 + ".yaml")
    scenario_file.write_text(resolve_scenario_path("sine").read_text())
    path = tmp_path / "sine.tlog"
    commands = write_faithful_log(path, None, scenario_name=str(scenario_file), named=scenario_text(scenario_file))
    assert recorded_scenario(path, 191) == str(scenario_file.resolve())
    assert recorded_output(path, 191) is None  # this log names no output: the config's (px4-actuator-control)
    assert main(["replay", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["commands_compared"], report["mismatches"]) == (commands, 0)
    # --scenario wins over the log's: the paper's reference is not the sine's, every command differs.
    assert main(["replay", str(path), "--scenario", "paper", "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["mismatches"] == commands


def test_a_log_naming_a_scenario_not_here_needs_scenario(tmp_path, capsys):
    path = tmp_path / "elsewhere.tlog"
    write_faithful_log(path, None, named="companion: scenario /nowhere/flown.yaml")
    assert main(["replay", str(path)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "recorded with scenario '/nowhere/flown.yaml', not found here" in error
    assert "give it with --scenario" in error
    assert main(["replay", str(path), "--scenario", "paper"]) == 0


def test_a_log_naming_no_scenario_replays_with_the_configs(tmp_path, capsys):
    """Logs written before the companion named its scenario (and foreign ones): the config's, as before."""
    path = tmp_path / "old.tlog"
    commands = write_faithful_log(path, None)
    assert recorded_scenario(path, 191) is None
    assert main(["replay", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["commands_compared"] == commands


def write_ardupilot_lua_log(path, scenario_name: str, samples: int = 80) -> int:
    """What the service records for ``--output ardupilot-lua``: the output's and the scenario's STATUSTEXTs
    first (as :class:`companion.service.Service` sends them), then AAC_SAMP in and AAC_MIX tables out;
    returns the number of tables."""
    scenario = load_scenario(scenario_name)
    companion = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    loop, _ = build_loop(ServiceConfig(output="ardupilot-lua"), scenario, companion)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    statustexts = StatustextEncoder(mavlink)
    motors = scenario.frame.motor_count
    tables = 0
    with TlogWriter(path) as tlog:

        def receive(msg, time_us):
            packet = msg.pack(vehicle)
            tlog.write(packet, time_us)
            return loop.handle(vehicle.decode(bytearray(packet)), time_us * 1e-6)

        for severity, text in [*loop.events, (mavlink.MAV_SEVERITY_INFO, scenario_text(scenario_name))]:
            for chunk in statustexts.messages(severity, text):
                tlog.write(chunk.pack(companion), 0)
        receive(vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0), 0)
        seq = 0
        for k in range(samples):
            t_us = (k + 1) * 10_000
            data = [0.0] * 58
            data[0:3] = [0.05 * (k % 7 - 3), -0.02, 0.01]  # rates that move at every sample
            data[3:7] = [0.01, -0.01, 0.0, 0.5]
            data[7], data[8], data[9] = float(seq), 1.0 if seq else 0.0, -9.8
            data[10:13] = [float("nan")] * 3
            for command in receive(vehicle.debug_float_array_encode(t_us, b"AAC_SAMP", motors, data), t_us):
                tlog.write(command.pack(companion), t_us)
                seq = command.array_id
                tables += 1
    return tables


def test_an_ardupilot_lua_log_replays_with_the_scenario_it_names(tmp_path, capsys):
    """The README's `companion replay LOG.tlog` on an ArduPilot log: no --scenario, no --output (the config's
    defaults are px4-actuator-control and `paper`, a different frame), every table recomputed."""
    path = tmp_path / "ardupilot.tlog"
    tables = write_ardupilot_lua_log(path, "ardupilot_hex_fault")
    assert tables > 0
    assert (recorded_output(path, 191), recorded_scenario(path, 191)) == ("ardupilot-lua", "ardupilot_hex_fault")
    assert main(["replay", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["output"] == "ardupilot-lua"
    assert (report["commands_recorded"], report["commands_compared"], report["mismatches"]) == (tables, tables, 0)
    # What it did before the log named its scenario: the config's `paper` (10 Hz) refuses the bridge's 100 Hz.
    assert main(["replay", str(path), "--scenario", "paper"]) == 2
    assert "disagrees with the autopilot's sample rate 100 Hz" in capsys.readouterr().err
