"""Service lifecycle: signals, systemd notification, config errors, following a restarted autopilot."""

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from companion.config import ServiceConfig
from companion.identity import RELOCK_SILENCE_S
from companion.loop import STREAM_END_TEXT
from companion.service import RunLimits, Service
from mavio.tlog import read_tlog
from mixers.scenario import load_scenario

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _commands_in(tlog) -> int:
    if not tlog.exists():
        return 0
    return sum(msg.get_srcComponent() == 191 and msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
               for _, msg in read_tlog(tlog))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_sigterm_notifies_systemd_checkpoints_closes_the_log_and_exits_0(processes, tmp_path):
    notify_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    notify.settimeout(20.0)
    checkpoint, tlog = tmp_path / "theta.json", tmp_path / "run.tlog"
    env = {**ENV, "NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "400000"}
    companion = subprocess.Popen(
        [PYTHON, "-m", "companion", "--log-json", "--log-level", "INFO", "run", "--scenario", "sine",
         "--connect", "udpin://127.0.0.1:0", "--checkpoint", str(checkpoint), "--tlog", str(tlog)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    stub = None
    try:
        port = processes.wait_for_line(companion, "listening on ").rsplit(":", 1)[1]
        stub = subprocess.Popen([PYTHON, "-m", "sitl_stub", "--scenario", "sine", "--connect",
                                 f"udpout://127.0.0.1:{port}"], stdout=subprocess.DEVNULL, env=ENV)
        messages = []  # READY=1 once locked onto the autopilot; WATCHDOG=1 every 0.2 s meanwhile
        while not any("READY=1" in m for m in messages) or sum("WATCHDOG=1" in m for m in messages) < 3:
            messages.append(notify.recv(4096).decode())
        # Answered samples on disk (the tlog is flushed at least once a second), not a guessed wait.
        deadline = time.monotonic() + 20.0
        while _commands_in(tlog) < 3:
            assert time.monotonic() < deadline, "no 3 commands in the tlog within 20 s"
            time.sleep(0.05)
        companion.send_signal(signal.SIGTERM)
        assert companion.wait(timeout=20) == 0
        tail = []
        notify.settimeout(1.0)
        try:
            while True:
                tail.append(notify.recv(4096).decode())
        except TimeoutError:
            pass
        assert any("STOPPING=1" in m for m in tail)
    finally:
        notify.close()
        if stub is not None:
            processes.stop(stub)
        processes.stop(companion)
    stderr = companion.stderr.read()
    companion.stderr.close()
    records = [json.loads(line) for line in stderr.splitlines() if line.startswith("{")]
    assert records and {"time", "level", "logger", "message"} <= set(records[0])
    assert any("locked onto autopilot" in r["message"] for r in records)
    saved = json.loads(checkpoint.read_text())
    assert saved["steps"] >= 3 and len(saved["theta_hat"]) == 6
    ours = [msg for _, msg in read_tlog(tlog) if msg.get_srcComponent() == 191]
    assert any(m.get_type() == "STATUSTEXT" and m.text == STREAM_END_TEXT for m in ours)
    assert sum(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in ours) == saved["steps"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("config", "message"),
    [
        ("scenario: paper\nconnect: udpin://0.0.0.0:14540\nsafety: {stale_after_periods: 0}\n",
         "safety.stale_after_periods: must be >= 1.0, found 0.0"),
        ("scenari: paper\n", "unknown key 'scenari'"),
        ("scenario: nowhere\n", "scenario 'nowhere': no such file"),
    ],
)
def test_run_config_errors_exit_2_naming_the_key(tmp_path, config, message):
    path = tmp_path / "config.yaml"
    path.write_text(config)
    result = subprocess.run([PYTHON, "-m", "companion", "run", "--config", str(path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.timeout(60)
def test_run_bad_connect_flag_exits_2():
    result = subprocess.run([PYTHON, "-m", "companion", "run", "--connect", "udp://1.2.3.4:5"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert "--connect: connection URL 'udp://1.2.3.4:5': unknown scheme 'udp'" in result.stderr


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_follows_an_autopilot_that_restarts_on_a_new_address(caplog):
    scenario = load_scenario("sine")
    service = Service(ServiceConfig(scenario="sine", connect="udpin://127.0.0.1:0"), scenario,
                      limits=RunLimits(duration_s=60.0))

    async def body():
        task = asyncio.create_task(service.run())
        while service.link is None or service.link.local_address is None:
            await asyncio.sleep(0.01)
        port = service.link.local_address[1]

        async def start_stub():
            return await asyncio.create_subprocess_exec(
                PYTHON, "-m", "sitl_stub", "--scenario", "sine", "--connect", f"udpout://127.0.0.1:{port}",
                stdout=asyncio.subprocess.DEVNULL, env=ENV)

        first = await start_stub()
        try:
            async with asyncio.timeout(20):
                while service.loop.counters.commands < 20:
                    await asyncio.sleep(0.05)
            first.send_signal(signal.SIGTERM)
            await first.wait()
            before = service.loop.counters.commands
            await asyncio.sleep(RELOCK_SILENCE_S + 0.5)
            second = await start_stub()  # same ids, new source port, clock restarted at 0
            try:
                async with asyncio.timeout(20):
                    while service.loop.counters.commands < before + 20:
                        await asyncio.sleep(0.05)
            finally:
                second.send_signal(signal.SIGTERM)
                await second.wait()
        finally:
            service.stop()
            await task
        return before

    before = asyncio.run(body())
    assert service.loop.counters.commands >= before + 20
    assert service.identity.relocks == 1, "old address silent, then a 2 s stream from the new one"
    assert any("re-locked" in record.getMessage() for record in caplog.records), "announced"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("program", ["companion", "sitl_stub"])
def test_a_port_in_use_exits_2_in_both_programs(program):
    """The same OSError gets the same exit code (2) and a one-line message from both CLIs."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        args = ["--scenario", "paper", "--connect", f"udpin://127.0.0.1:{port}"]
        if program == "companion":
            args.insert(0, "run")
        result = subprocess.run([PYTHON, "-m", program, *args], capture_output=True, text=True, timeout=60,
                                stdin=subprocess.DEVNULL)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    error = result.stderr.splitlines()[-1]
    assert error.startswith(f"{program.replace('_', '-')}: ") and str(port) in error, result.stderr
