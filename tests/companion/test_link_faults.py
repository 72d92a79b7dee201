"""Link faults: starting into a stream, links that close and come back, a wedged event loop."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.notify import SystemdNotifier
from companion.service import RunLimits, Service
from mavio.codec import MavlinkCodec
from mixers.scenario import load_scenario, resolve_scenario_path

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Flood(threading.Thread):
    """An autopilot (1/1) already streaming HEARTBEAT + ATTITUDE at ~5,000 msg/s to a port."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        codec = MavlinkCodec(1, 1, dialect="ardupilotmega")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            k = 0
            while not self.stop.is_set():
                msg = (codec.mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
                       if k % 100 == 0 else codec.mav.attitude_encode(k, 0, 0, 0, 0.0, 0.0, 0.0))
                sock.sendto(codec.encode(msg), ("127.0.0.1", self.port))
                self.sent += 1
                k += 1
                if k % 50 == 0:
                    time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_start_while_the_autopilot_is_already_streaming(tmp_path: Path) -> None:
    for attempt in range(5):
        port = free_udp_port()
        flood = Flood(port)
        flood.start()
        try:
            while flood.sent < 500:
                time.sleep(0.01)
            summary = tmp_path / f"summary-{attempt}.json"
            result = subprocess.run(
                [PYTHON, "-m", "companion", "run", "--scenario", "paper", "--connect", f"udpin://127.0.0.1:{port}",
                 "--duration", "1", "--summary-json", str(summary)],
                capture_output=True, text=True, timeout=60, env=ENV, check=False)
        finally:
            flood.stop.set()
            flood.join()
        assert result.returncode == 0, result.stderr
        assert "Traceback" not in result.stderr
        assert json.loads(summary.read_text())["counters"]["commands"] > 0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


async def start_tcp_stub(port: int) -> tuple[asyncio.subprocess.Process, float]:
    """The stub as a tcpin server on ``port``; returns it and when it said it was listening."""
    stub = await asyncio.create_subprocess_exec(
        PYTHON, "-m", "sitl_stub", "--scenario", "sine", "--connect", f"tcpin://127.0.0.1:{port}",
        stdout=asyncio.subprocess.PIPE, env=ENV)
    assert stub.stdout is not None
    async with asyncio.timeout(20):
        line = await stub.stdout.readline()
    assert b"listening on" in line, line
    return stub, time.monotonic()


async def wait_for_commands(service: Service, count: int, timeout_s: float) -> float:
    async with asyncio.timeout(timeout_s):
        while service.loop.counters.commands < count:
            await asyncio.sleep(0.005)
    return time.monotonic()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_tcp_link_dropped_and_restored_is_answering_within_2_s(caplog) -> None:
    port = free_tcp_port()
    scenario = load_scenario("sine")
    service = Service(ServiceConfig(scenario="sine", connect=f"tcp://127.0.0.1:{port}"), scenario,
                      limits=RunLimits(duration_s=60.0))
    answering_after_s: list[float] = []

    async def main() -> None:
        stub, _ = await start_tcp_stub(port)
        task = asyncio.create_task(service.run())
        try:
            for _ in range(3):
                await wait_for_commands(service, service.loop.counters.commands + 20, 20.0)
                stub.kill()  # the peer vanishes: the connection closes
                await stub.wait()
                async with asyncio.timeout(10):
                    while service.link is None or not service.link.closed:
                        await asyncio.sleep(0.005)
                await asyncio.sleep(0.5)  # down for a while: the service retries meanwhile
                before = service.loop.counters.commands
                stub, back_s = await start_tcp_stub(port)
                answering_after_s.append(await wait_for_commands(service, before + 1, 10.0) - back_s)
        finally:
            service.stop()
            await task
            if stub.returncode is None:
                stub.kill()
                await stub.wait()

    asyncio.run(main())
    print(f"answering again {', '.join(f'{t:.3f}' for t in answering_after_s)} s after the peer's return; "
          f"link lost -> re-opened {', '.join(f'{t:.3f}' for t in service.reconnect_times_s)} s")
    # A killed peer's listening socket can outlive its connection by a moment: a re-open then
    # succeeds and is reset at once, and counts as one more reconnect.
    assert service.reconnects >= 3
    assert max(answering_after_s) < 2.0
    assert service.exit_code == 0
    assert sum("lost: re-opening" in record.getMessage() for record in caplog.records) == service.reconnects
    assert sum("re-opened after" in record.getMessage() for record in caplog.records) >= 2, "said so (STATUSTEXT)"


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_without_reconnect_a_lost_link_stops_the_service_with_exit_1() -> None:
    port = free_tcp_port()
    scenario = load_scenario("sine")
    service = Service(ServiceConfig(scenario="sine", connect=f"tcp://127.0.0.1:{port}", reconnect=False),
                      scenario, limits=RunLimits(duration_s=60.0))

    async def main() -> float:
        stub, _ = await start_tcp_stub(port)
        task = asyncio.create_task(service.run())
        await wait_for_commands(service, 20, 20.0)
        stub.kill()
        await stub.wait()
        killed_s = time.monotonic()
        async with asyncio.timeout(10):
            await task
        return time.monotonic() - killed_s

    stopped_after_s = asyncio.run(main())
    assert service.exit_code == 1
    assert stopped_after_s < 5.0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_watchdog_is_fed_by_answered_samples_not_by_a_timer(tmp_path: Path) -> None:
    notify_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    notify.setblocking(False)
    # Telemetry at 100 Hz, ten samples per 0.1 s feed check: at the sine scenario's own 10 Hz a
    # check now and then saw no new sample and rightly fed the dog ("nothing to answer"), which
    # made the stuck-handler count 1 in a loaded CI run.
    sine_100_hz = tmp_path / "sine_100_hz.yaml"
    sine_text = resolve_scenario_path("sine").read_text(encoding="utf-8")
    sine_100_hz.write_text(sine_text.replace("rate_hz: 10\n", "rate_hz: 100\n"), encoding="utf-8")
    scenario = load_scenario(sine_100_hz)
    assert scenario.rate_hz == 100
    service = Service(ServiceConfig(scenario=str(sine_100_hz), connect="udpin://127.0.0.1:0"), scenario,
                      limits=RunLimits(duration_s=60.0))
    service.notifier = SystemdNotifier({"NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "200000"})

    async def watchdogs_during(seconds: float) -> int:
        """WATCHDOG=1 datagrams received over the next ``seconds``."""
        loop = asyncio.get_running_loop()
        count, end = 0, loop.time() + seconds
        drain()
        while (left := end - loop.time()) > 0:
            try:
                data = await asyncio.wait_for(loop.sock_recv(notify, 4096), left)
            except TimeoutError:
                break
            count += b"WATCHDOG=1" in data
        return count

    counts: dict[str, int] = {}

    def drain() -> None:
        """Forget datagrams queued before a phase starts."""
        with contextlib.suppress(BlockingIOError):
            while True:
                notify.recv(4096)

    async def main() -> None:
        task = asyncio.create_task(service.run())
        while service.link is None or service.link.local_address is None:
            await asyncio.sleep(0.01)
        stub = await asyncio.create_subprocess_exec(
            PYTHON, "-m", "sitl_stub", "--scenario", str(sine_100_hz), "--connect",
            f"udpout://127.0.0.1:{service.link.local_address[1]}", stdout=asyncio.subprocess.DEVNULL, env=ENV)
        try:
            await wait_for_commands(service, 20, 20.0)
            counts["answering"] = await watchdogs_during(1.0)
            real_handle = service.loop.handle
            service.loop.handle = lambda *args, **kwargs: None  # type: ignore[method-assign]
            await asyncio.sleep(0.25)  # the feed already on its way
            counts["stuck handler"] = await watchdogs_during(1.0)
            service.loop.handle = real_handle  # type: ignore[method-assign]
            counts["recovered"] = await watchdogs_during(1.0)
            asyncio.get_running_loop().call_soon(time.sleep, 1.0)  # a blocking call wedges the event loop
            counts["wedged loop"] = await watchdogs_during(0.9)
            stub.send_signal(signal.SIGTERM)
            await stub.wait()
            await asyncio.sleep(0.3)
            counts["no telemetry"] = await watchdogs_during(1.0)  # nothing to answer: a legitimate wait
        finally:
            if stub.returncode is None:
                stub.kill()
                await stub.wait()
            service.stop()
            await task

    try:
        asyncio.run(main())
    finally:
        notify.close()
    print(f"WATCHDOG=1 per second: {counts}")
    assert counts["answering"] >= 5  # every 0.1 s, minus scheduling
    assert counts["stuck handler"] == 0
    assert counts["recovered"] >= 5
    assert counts["wedged loop"] == 0
    assert counts["no telemetry"] >= 5


class PtyAutopilot:
    """An autopilot on the master side of a pseudo-terminal; the service opens the slave by a
    symlink, which a re-plugged adapter (a new pty) takes over, as udev names a USB serial device."""

    def __init__(self, link_path: Path) -> None:
        self.link_path = link_path
        self.codec = MavlinkCodec(1, 1, dialect="ardupilotmega")
        self.reader = MavlinkCodec(255, 190, dialect="ardupilotmega")
        self.commands = 0
        self.master = -1
        self.t_ms = 0

    def plug(self) -> None:
        self.master, slave = os.openpty()
        os.set_blocking(self.master, False)
        device = os.ttyname(slave)
        os.close(slave)  # the service opens it by name
        temporary = self.link_path.with_suffix(".new")
        temporary.unlink(missing_ok=True)
        temporary.symlink_to(device)
        temporary.replace(self.link_path)
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def unplug(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)  # the slave side now reads EIO: the device is gone
        self.master = -1

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return
        for msg in self.reader.parse(data):
            if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                self.commands += 1

    def send_sample(self) -> None:
        if self.master < 0:
            return
        self.t_ms += 100
        packets = self.codec.encode(self.codec.mav.attitude_encode(self.t_ms, 0, 0, 0, 0.0, 0.0, 0.0))
        if self.t_ms % 1000 == 0 or self.t_ms == 100:
            packets = self.codec.encode(self.codec.mav.heartbeat_encode(
                mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)) + packets
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self.master, packets)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_serial_device_lost_and_replugged_is_answering_again(tmp_path: Path) -> None:
    device = tmp_path / "ttyAUTOPILOT"
    scenario = load_scenario("sine")
    autopilot = PtyAutopilot(device)
    back_after_s: list[float] = []

    async def main() -> None:
        autopilot.plug()
        service = Service(ServiceConfig(scenario="sine", connect=f"serial://{device}?baud=921600"), scenario,
                          limits=RunLimits(duration_s=30.0))
        task = asyncio.create_task(service.run())

        async def stream_until(count: int) -> None:
            async with asyncio.timeout(10):
                while autopilot.commands < count:
                    autopilot.send_sample()
                    await asyncio.sleep(0.01)

        try:
            await stream_until(20)
            for _ in range(2):
                autopilot.unplug()
                async with asyncio.timeout(5):
                    while service.link is None or not service.link.closed:
                        await asyncio.sleep(0.005)
                await asyncio.sleep(0.5)
                before = autopilot.commands
                autopilot.plug()
                plugged_s = time.monotonic()
                await stream_until(before + 5)
                back_after_s.append(time.monotonic() - plugged_s)
        finally:
            service.stop()
            await task
            if autopilot.master >= 0:
                autopilot.unplug()
        assert service.reconnects == 2

    asyncio.run(main())
    print(f"serial: answering again {', '.join(f'{t:.3f}' for t in back_after_s)} s after the device returned")
    assert max(back_after_s) < 2.0
