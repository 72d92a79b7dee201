"""The companion against the SITL stub over real sockets (separate processes, loopback).

Tolerance for "demo equals offline simulation": the stub receives float32 motor
commands and the companion float32 rates (the MAVLink fields), each with a
relative resolution of 2^-24 = 6e-8. Carried around a closed loop with an
adaptive gain of ~8e5 for 600 steps this gives measured differences of 1e-6 of
each column's peak; we allow 1e-5 of the peak (10x margin) and nothing more.
"""

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import LoopState
from companion.service import RunLimits, Service
from companion.simulation import simulate
from companion.trajectory import read_trajectory_csv
from mavio import eventloop
from mavio.codec import MavlinkCodec
from mavio.tlog import read_tlog
from mavio.transport import open_link
from mixers.scenario import load_scenario

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
FLOAT32_TOLERANCE = 1e-5  # of each column's peak; see the module docstring


def relative_to_peak(a, b, floor=1e-300):
    """``max |a - b|`` over the larger of ``b``'s peak and ``floor`` (a column that stays ~0 is judged on the
    floor's scale, not on its own vanishing peak)."""
    return np.abs(a - b).max() / max(np.abs(b).max(), floor)


def start_stub(scenario, connect, *args):
    process = subprocess.Popen([PYTHON, "-m", "sitl_stub", "--scenario", str(scenario), "--connect", connect, *args],
                               stdout=subprocess.PIPE, text=True, env=ENV)
    return process


def fly_lockstep(processes, tmp_path, scenario, *companion_args, steps=None, router=None, stub_args=()):
    """companion run (udpin, port 0) + sitl-stub --lockstep (udpout); returns (exit code, stderr, summary)."""
    summary_path = tmp_path / f"summary-{time.monotonic_ns()}.json"
    steps = steps or load_scenario(scenario).step_count
    companion = subprocess.Popen(
        [PYTHON, "-m", "companion", "run", "--scenario", str(scenario), "--connect", "udpin://127.0.0.1:0",
         "--max-steps", str(steps), "--summary-json", str(summary_path), *companion_args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    stub = None
    try:
        port = int(processes.wait_for_line(companion, "listening on ").rsplit(":", 1)[1])
        target = port if router is None else router(port)
        stub = start_stub(scenario, f"udpout://127.0.0.1:{target}", "--lockstep", *stub_args)
        code = companion.wait(timeout=120)
    finally:
        if stub is not None:
            processes.stop(stub)
        processes.stop(companion)
    stderr = companion.stderr.read()
    companion.stderr.close()
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    return code, stderr, summary


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`companion demo` as a user runs it (README's first command), in a fresh directory."""
    folder = tmp_path_factory.mktemp("demo")
    result = subprocess.run([PYTHON, "-m", "companion", "demo", "--json", "--trajectory", "demo.csv"],
                            capture_output=True, text=True, timeout=300, cwd=folder, env=ENV)
    assert result.returncode == 0, result.stderr
    return folder, json.loads(result.stdout)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_demo_trajectory_equals_offline_simulation(demo):
    folder, summary = demo
    live = read_trajectory_csv(folder / "demo.csv")
    scenario = load_scenario("paper")
    offline = simulate(scenario)
    design = scenario.design()
    assert (summary["eta0"], summary["eta0_max"]) == (8.3585e5, design.eta0_max)
    offline_error = offline.error_norm_rad_s
    assert summary["rms_error_rad_s"] == pytest.approx(np.sqrt(np.mean(offline_error**2)), rel=FLOAT32_TOLERANCE)
    # The final error is a small difference of float32-rounded rates: 1e-3 relative (measured
    # 2.357e-4 rad/s offline).
    assert summary["final_error_rad_s"] == pytest.approx(offline_error[-1], rel=1e-3)
    assert len(live["t"]) == scenario.step_count
    assert_allclose(live["t"], offline.t_s, rtol=0, atol=1e-12)
    for i in range(3):
        assert relative_to_peak(live[f"x_{i + 1}"], offline.x[:, i]) < FLOAT32_TOLERANCE
        assert relative_to_peak(live[f"xr_{i + 1}"], offline.x_r[:, i]) < FLOAT32_TOLERANCE
    for i in range(6):
        assert relative_to_peak(live[f"u_{i + 1}"], offline.u[:, i]) < FLOAT32_TOLERANCE
    theta = np.array(summary["theta_hat"])
    assert np.array_equal(theta[3:], -theta[:3]), "rows 4-6 are exactly minus rows 1-3 (README)"
    assert_allclose(theta, offline.theta_hat[-1], rtol=0, atol=FLOAT32_TOLERANCE * np.abs(theta).max())
    assert (folder / summary["plot"]).read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_demo_tlog_is_readable_and_replays_bit_for_bit(demo):
    folder, summary = demo
    tlog = folder / summary["tlog"]
    connection = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (msg := connection.recv_match()) is not None:
        types.add(msg.get_type())
    connection.close()
    assert {"HEARTBEAT", "ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET"} <= types
    dump = subprocess.run([PYTHON, str(Path(PYTHON).parent / "mavlogdump.py"), "--types", "ATTITUDE", str(tlog)],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0 and dump.stdout.count("ATTITUDE") >= 600
    replay = subprocess.run([PYTHON, "-m", "companion", "replay", str(tlog), "--json"], capture_output=True,
                            text=True, timeout=120)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    report = json.loads(replay.stdout)
    assert report["samples"] == 600 and report["commands_compared"] == 600 and report["mismatches"] == 0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_replay_with_another_controller_reports_mismatches(demo):
    folder, summary = demo
    replay = subprocess.run([PYTHON, "-m", "companion", "replay", str(folder / summary["tlog"]), "--json",
                             "--scenario", "square_fault"], capture_output=True, text=True, timeout=120)
    assert replay.returncode == 1
    report = json.loads(replay.stdout)
    assert report["commands_compared"] == 600 and report["mismatches"] > 0
    assert report["first_mismatches"][0]["reason"] == "commands differ"


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("log", "records", "samples", "gaps"), [
    ("arducopter-quad-2018-09-17.tlog", 29475, 901, 692),
    ("arducopter-quad-2018-09-25.tlog", 53446, 2530, 1193),
])
def test_replay_of_real_arducopter_logs(flight_logs, log, records, samples, gaps):
    replay = subprocess.run([PYTHON, "-m", "companion", "replay", str(flight_logs / log), "--json"],
                            capture_output=True, text=True, timeout=240)
    assert replay.returncode == 0, replay.stderr
    report = json.loads(replay.stdout)
    assert report["autopilot"] == [1, 1]
    assert report["records"] == records
    # Every ATTITUDE after the first HEARTBEAT (one arrives before it) is a sample, except those the
    # sample gate finds farther from the one-step prediction of the paper's frame than it allows:
    # a real quadrotor flown at 1-3 Hz is not that vehicle.
    skipped = report["skipped"]
    assert report["samples"] + skipped["unpredicted"] == samples == report["message_counts"]["ATTITUDE"] - 1
    assert 0 < skipped["unpredicted"] < 0.05 * samples
    assert skipped["non_finite"] == skipped["implausible"] == skipped["not_newer"] == skipped["early"] == 0
    assert (report["commands_compared"], report["mismatches"]) == (0, 0)
    # ATTITUDE at 1-3 Hz is one long series of gaps for a 10 Hz controller.
    assert report["gaps"] == gaps
    assert len(report["would_command"]["mean"]) == 6
    assert all(0.0 <= v <= 1.0 for v in report["would_command"]["max"])


def scenario_file(tmp_path, **changes):
    data = {
        "vehicle": "paper_hexacopter", "model": "linear", "rate_hz": 100, "duration_s": 10,
        "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
        "reference": {"type": "constant", "value_deg_s": [5, 5, 5]},
        "effectiveness": [1, 0.8, 0.7, 0.9, 1, 0.9],
        "adaptation": {"enabled": True, "eta0": "max", "R": 1.0},
    }
    data.update(changes)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


async def run_service_with_stub(service, scenario, stub_args, body=None):
    """Run ``service`` in this process and the stub as a subprocess pointed at it."""
    task = asyncio.create_task(service.run())
    while service.link is None or service.link.local_address is None:
        await asyncio.sleep(0.01)
    port = service.link.local_address[1]
    scheme = "udpout" if service.config.connect.startswith("udpin") else "tcpin"
    stub = await asyncio.create_subprocess_exec(
        PYTHON, "-m", "sitl_stub", "--scenario", str(scenario), "--connect", f"{scheme}://127.0.0.1:{port}",
        *stub_args, stdout=asyncio.subprocess.DEVNULL, env=ENV)
    try:
        if body is not None:
            await body()
        await task
    finally:
        if stub.returncode is None:
            stub.send_signal(signal.SIGTERM)
        async with asyncio.timeout(10):
            await stub.wait()
    return stub.returncode


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_real_time_100_hz_answers_every_sample(tmp_path, capsys):
    # The paper's yaw pole (-0.1 /s) needs a minute to settle; a faster reference model settles in 10 s.
    scenario_path = scenario_file(tmp_path, reference_model={"continuous_A": [[-2, -2, 0], [2, -2, 0], [0, 0, -2]]})
    scenario = load_scenario(scenario_path)
    tlog = tmp_path / "rt.tlog"
    config = ServiceConfig(scenario=str(scenario_path), connect="udpin://127.0.0.1:0", tlog=tlog)
    service = Service(config, scenario, limits=RunLimits(duration_s=10.0), record=True)
    service.latencies_ns = []
    eventloop.run(run_service_with_stub(service, scenario_path, ["--duration", "12"]))  # the CLI's loop
    attitude_after_lock, locked = 0, False
    for _, msg in read_tlog(tlog):
        if msg.get_srcComponent() != 1:
            continue
        locked = locked or msg.get_type() == "HEARTBEAT"
        attitude_after_lock += locked and msg.get_type() == "ATTITUDE"
    counters = service.loop.counters
    # How many samples a 10 s run brings depends on the machine's load (763 of 1000 measured with 4 busy processes
    # on 2 cores); that every one after the lock is answered does not.
    assert attitude_after_lock > 300, "seconds of real-time telemetry"
    assert counters.skipped == 0
    # Every sample after the lock is answered; the one in flight when the run ends may not be.
    assert attitude_after_lock - 1 <= counters.commands <= attitude_after_lock
    trajectory = service.trajectory()
    error = trajectory.error_norm_rad_s
    # Offline (lockstep) the same scenario ends at ||e|| = 1.4e-8 rad/s after a peak of 7.9e-3 (10 s); a run on a
    # loaded machine covers fewer seconds (7.6 s with 4 busy processes on 2 cores: 7e-5).
    assert error[-1] < 0.05 * error.max()
    latencies_us = np.array(service.latencies_ns) / 1e3
    with capsys.disabled():
        print(f"\nreal-time 100 Hz: {counters.commands} commands; sample received -> command sent: "
              f"p50 {np.percentile(latencies_us, 50):.1f} us, p99 {np.percentile(latencies_us, 99):.1f} us, "
              f"max {latencies_us.max():.1f} us; final ||e|| {error[-1]:.2e} rad/s")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_telemetry_loss_hands_control_back_and_resumes_without_jump(processes, tmp_path):
    scenario_path = scenario_file(tmp_path, duration_s=30)
    scenario = load_scenario(scenario_path)
    # The stub serves TCP so that a ground station (this test) can connect beside the companion and
    # switch the stub's telemetry off and on with its SIM_TELEM_EN parameter.
    stub = subprocess.Popen([PYTHON, "-m", "sitl_stub", "--scenario", str(scenario_path), "--connect",
                             "tcpin://127.0.0.1:0", "--duration", "30"], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        port = int(processes.wait_for_line(stub, "listening on ").rsplit(":", 1)[1])
        config = ServiceConfig(scenario=str(scenario_path), connect=f"tcp://127.0.0.1:{port}")
        service = Service(config, scenario, limits=RunLimits(duration_s=25.0), record=True)
        statustexts: list[str] = []

        async def scenario_body():
            gcs_codec = MavlinkCodec(255, 190)

            def on_gcs_bytes(data, source):
                for msg in gcs_codec.parse(data):
                    if msg.get_type() == "STATUSTEXT" and msg.get_srcComponent() == 1:
                        statustexts.append(msg.text)

            task = asyncio.create_task(service.run())
            gcs = await open_link(f"tcp://127.0.0.1:{port}", on_bytes=on_gcs_bytes)
            try:
                async with asyncio.timeout(20):
                    while service.loop.counters.commands < 200:
                        await asyncio.sleep(0.05)
                    gcs.send(gcs_codec.encode(gcs_codec.mav.param_set_encode(1, 1, b"SIM_TELEM_EN", 0.0,
                                                                             mavlink.MAV_PARAM_TYPE_REAL32)))
                    while service.loop.state is not LoopState.STALE:
                        await asyncio.sleep(0.01)
                    commands_at_loss = service.loop.counters.commands
                    while not any("fallback" in text for text in statustexts):
                        await asyncio.sleep(0.05)
                    assert service.loop.counters.commands == commands_at_loss, "no commands while stale"
                    gcs.send(gcs_codec.encode(gcs_codec.mav.param_set_encode(1, 1, b"SIM_TELEM_EN", 1.0,
                                                                             mavlink.MAV_PARAM_TYPE_REAL32)))
                    while service.loop.counters.commands < commands_at_loss + 200:
                        await asyncio.sleep(0.05)
            finally:
                service.stop()
                await task
                await gcs.close()
            return commands_at_loss

        commands_at_loss = asyncio.run(scenario_body())
    finally:
        processes.stop(stub)
    assert service.loop.counters.resyncs == 1
    trajectory = service.trajectory()
    k = commands_at_loss  # first step after the outage
    assert trajectory.t_s[k] - trajectory.t_s[k - 1] > 0.5, "the stub flew on its own fallback meanwhile"
    assert np.array_equal(trajectory.theta_hat[k], trajectory.theta_hat[k - 1]), "no jump in theta_hat"
    assert_allclose(trajectory.x[k], trajectory.x_r[k], atol=0), "tracking restarts from the measured state"
    assert any("resumed" in text or "released" in text or "offboard" in text for text in statustexts[1:])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_restart_continues_from_checkpoint_and_ignores_a_truncated_one(processes, tmp_path):
    checkpoint = tmp_path / "theta.json"
    code, stderr, first = fly_lockstep(processes, tmp_path, "paper", "--checkpoint", str(checkpoint), steps=100)
    assert code == 0, stderr
    saved = json.loads(checkpoint.read_text())
    assert saved["theta_hat"] == first["theta_hat"] and saved["steps"] == 100
    # One step: the first sample only synchronises (no adaptation), so theta_hat is the restored one.
    code, stderr, second = fly_lockstep(processes, tmp_path, "paper", "--checkpoint", str(checkpoint), steps=1)
    assert code == 0, stderr
    assert second["theta_hat"] == saved["theta_hat"]
    text = checkpoint.read_text()
    checkpoint.write_text(text[: len(text) // 3])
    code, stderr, third = fly_lockstep(processes, tmp_path, "paper", "--checkpoint", str(checkpoint), steps=1)
    assert code == 0, stderr
    assert "corrupt or truncated" in stderr and "ignored" in stderr
    assert np.all(np.array(third["theta_hat"]) == 0.0)
    assert json.loads(checkpoint.read_text())["steps"] == 1, "rewritten whole on shutdown"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_stray_sender_never_redirects_the_actuator_stream(tmp_path):
    scenario_path = scenario_file(tmp_path, rate_hz=10, duration_s=600)
    scenario = load_scenario(scenario_path)
    config = ServiceConfig(scenario=str(scenario_path), connect="udpin://127.0.0.1:0")
    service = Service(config, scenario, limits=RunLimits(max_steps=6000))
    received_by_rogue: list[str] = []

    async def rogue():
        while service.loop.counters.commands < 20:
            await asyncio.sleep(0.01)
        codec = MavlinkCodec(1, 1)
        port = service.link.local_address[1]

        def on_bytes(data, source):
            received_by_rogue.extend(m.get_type() for m in codec.parse(data))

        link = await open_link(f"udpout://127.0.0.1:{port}", on_bytes=on_bytes)
        try:
            for k in range(20):  # pretends to be the autopilot: same ids, newer samples, crazy rates
                link.send(codec.encode(codec.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR,
                                                                  mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)))
                link.send(codec.encode(codec.mav.attitude_encode(10_000_000 + k, 0, 0, 0, 1.0, 1.0, 1.0)))
                await asyncio.sleep(0.002)
            await asyncio.sleep(0.3)  # time for any (wrong) reply to arrive
        finally:
            await link.close()

    asyncio.run(run_service_with_stub(service, scenario_path, ["--lockstep"], body=rogue))
    assert received_by_rogue == [], "nothing is ever sent to a stray sender"
    assert service.loop.counters.commands == 6000, "the real vehicle was flown to the end"
    # The rogue used the autopilot's ids; on udpin the companion listens only to the locked address,
    # so none of its samples reached the controller (signing will defend the ids on shared links).
    assert service.foreign_packets == 40
    counters = service.loop.counters
    assert (counters.reboots, counters.resyncs, counters.skipped) == (0, 0, 0)


def mavproxy_router(mavproxy, processes, tmp_path):
    started = []

    def start(companion_port):
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            master_port = probe.getsockname()[1]
        process = subprocess.Popen(
            [*mavproxy, f"--master=udpin:127.0.0.1:{master_port}",
             f"--out=udpout:127.0.0.1:{companion_port}", "--non-interactive", "--nowait",
             f"--state-basedir={tmp_path}", "--default-modules=", "--streamrate=-1"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, cwd=tmp_path)
        started.append(process)
        processes.wait_for_udp_port(process, master_port)  # MAVProxy binds its master socket after start-up
        return master_port

    return start, started


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_mavproxy_router_does_not_change_the_result(mavproxy, processes, tmp_path, demo):
    _, direct = demo
    start, routers = mavproxy_router(mavproxy, processes, tmp_path)
    try:
        code, stderr, routed = fly_lockstep(processes, tmp_path, "paper", router=start)
    finally:
        for process in routers:
            processes.stop(process)
    assert code == 0, stderr
    assert routed["steps"] == direct["steps"] == 600
    assert routed["theta_hat"] == direct["theta_hat"], "bit-identical through the router"
    assert routed["rms_error_rad_s"] == direct["rms_error_rad_s"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_highres_imu_telemetry_gives_the_same_flight(processes, tmp_path, demo):
    _, via_attitude = demo
    config = tmp_path / "highres.yaml"
    config.write_text("scenario: paper\ntelemetry: highres_imu\n")
    code, stderr, via_imu = fly_lockstep(processes, tmp_path, "paper", "--config", str(config),
                                         stub_args=("--highres-imu",))
    assert code == 0, stderr
    assert via_imu["steps"] == 600
    # The same float32 rates in another message: the same commands, the same estimate.
    assert via_imu["theta_hat"] == via_attitude["theta_hat"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_operator_rate_commands_over_mavlink(tmp_path):
    scenario = load_scenario("sine")
    config = ServiceConfig(scenario="sine", connect="udpin://127.0.0.1:0", reference_source="mavlink",
                           operators=((255, 190),))
    service = Service(config, scenario, limits=RunLimits(max_steps=3000), record=True)
    command_rad_s = (0.1, -0.05, 0.02)

    async def operator():
        while service.loop.counters.commands < 50:
            await asyncio.sleep(0.001)
        codec = MavlinkCodec(255, 190)  # a ground station on its own address
        link = await open_link(f"udpout://127.0.0.1:{service.link.local_address[1]}")
        try:
            link.send(codec.encode(codec.mav.set_attitude_target_encode(
                0, 1, 191, 0b10000000, [1.0, 0.0, 0.0, 0.0], *command_rad_s, 0.5)))
            await asyncio.sleep(0.2)
        finally:
            await link.close()

    asyncio.run(run_service_with_stub(service, "sine", ["--lockstep"], body=operator))
    assert service.loop.counters.operator_commands == 1
    trajectory = service.trajectory()
    assert np.all(trajectory.r[:50] == 0.0), "no command yet: hold zero rates"
    commanded = np.array(command_rad_s, dtype=np.float32).astype(float)
    switched = int(np.argmax(np.any(trajectory.r != 0.0, axis=1)))
    assert np.all(trajectory.r[switched:] == commanded)
    # 250 s later the vehicle flies the operator's rates (unit DC gain of the reference model).
    assert_allclose(trajectory.x[-1], commanded, atol=1e-4)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_demo_of_moments_and_thrust_on_the_rigid_body_equals_simulate(tmp_path):
    """Issue 9: the live loop over MAVLink with a moments_and_thrust rigid-body scenario matches
    `simulate` of the same scenario to the float32 precision of the link."""
    result = subprocess.run([PYTHON, "-m", "companion", "demo", "--scenario", "hover_motor_fault", "--json",
                             "--trajectory", "demo.csv"], cwd=tmp_path, capture_output=True, text=True,
                            timeout=240, env=ENV)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    scenario = load_scenario("hover_motor_fault")
    assert scenario.model == "rigid_body" and scenario.allocation.axes == "moments_and_thrust"
    offline = simulate(scenario)
    live = read_trajectory_csv(tmp_path / "demo.csv")
    assert len(live["t"]) == scenario.step_count
    # INDI holds the rates at ~1e-9 rad/s here: rates are judged on a 0.01 rad/s scale (the float32 commands
    # move them by ~1e-12 rad/s; measured 3e-12).
    for i in range(3):
        assert relative_to_peak(live[f"x_{i + 1}"], offline.x[:, i], 0.01) < FLOAT32_TOLERANCE
        assert relative_to_peak(live[f"xr_{i + 1}"], offline.x_r[:, i], 0.01) < FLOAT32_TOLERANCE
    for i in range(6):  # absolute squared speeds: the peak is the hover trim, 6e5 (rad/s)^2
        assert relative_to_peak(live[f"u_{i + 1}"], offline.u[:, i]) < FLOAT32_TOLERANCE
    theta = np.array(summary["theta_hat"])
    assert theta.shape == (6, 4)
    assert_allclose(theta, offline.theta_hat[-1], rtol=0, atol=FLOAT32_TOLERANCE * np.abs(theta).max())
    assert summary["final_error_rad_s"] < 0.01
    # Tilt from the stub's ATTITUDE roll and pitch (float32) equals the plant's own.
    assert summary["max_tilt_deg"] == pytest.approx(np.rad2deg(np.nanmax(offline.tilt_rad)), rel=1e-5)
    # EFF_i from ATTITUDE telemetry (no accelerometer): the moment equations alone still name motor 1.
    assert int(np.argmin(summary["effectiveness_estimate"])) == 0
    # Replay recomputes every absolute-speed command bit for bit.
    replay = subprocess.run([PYTHON, "-m", "companion", "replay", str(tmp_path / summary["tlog"]), "--json",
                             "--scenario", "hover_motor_fault"], capture_output=True, text=True, timeout=120)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    report = json.loads(replay.stdout)
    assert report["commands_compared"] == scenario.step_count and report["mismatches"] == 0
