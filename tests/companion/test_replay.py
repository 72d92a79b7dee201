"""companion.replay on logs written here, in-process (the end-to-end replays are in test_e2e.py)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import STREAM_END_TEXT, build_loop
from companion.replay import replay_log
from mavio.statustext import CHUNK_BYTES, StatustextEncoder
from mavio.tlog import TlogWriter
from mixers.scenario import load_scenario

SAMPLES = 40


def write_faithful_log(path, statustext: str | None, *, at_sample: int = SAMPLES // 2) -> int:
    """What the service records: the autopilot's packets in, the loop's commands out, and one
    STATUSTEXT of the companion's half-way; returns the number of commands written."""
    scenario = load_scenario("paper")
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
