"""Link faults: starting into a stream, links that close and come back, a wedged event loop."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec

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
                capture_output=True, text=True, timeout=60, env=ENV)
        finally:
            flood.stop.set()
            flood.join()
        assert result.returncode == 0, result.stderr
        assert "Traceback" not in result.stderr
        assert json.loads(summary.read_text())["counters"]["commands"] > 0
