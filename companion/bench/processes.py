"""Starting and stopping the benchmark's processes (all bounded in time, all reaped)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import IO, Any

START_TIMEOUT_S = 30.0
_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


class BenchError(RuntimeError):
    """A benchmark process failed to start or to report."""


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def free_udp_port() -> int:
    """A loopback port free right now, for peers that cannot report the one they bound (MAVSDK)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def stop(process: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM, SIGKILL after ``timeout_s``; always reaped."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
    process.wait(timeout=timeout_s)


@contextmanager
def started(command: Sequence[str], env: dict[str, str] | None = None) -> Iterator[tuple[subprocess.Popen, IO[str]]]:
    """A process with stdout piped (text) and stderr kept in a temporary file (for errors); ``env``
    adds to the environment."""
    with tempfile.TemporaryFile("w+") as stderr:
        process = subprocess.Popen(list(command), stdout=subprocess.PIPE, stderr=stderr, text=True,
                                   env={**_ENV, **(env or {})})
        try:
            yield process, stderr
        finally:
            stop(process)
            if process.stdout is not None:
                process.stdout.close()


def error_tail(stderr: IO[str], lines: int = 5) -> str:
    """The last lines a process wrote to its (temporary-file) stderr, on one line."""
    stderr.seek(0)
    text = stderr.read()
    return " | ".join(text.strip().splitlines()[-lines:])


def wait_for_line(process: subprocess.Popen, marker: str, what: str, stderr: IO[str]) -> str:
    """The first stdout line containing ``marker`` (the process's own output, no sleeping)."""
    assert process.stdout is not None
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            raise BenchError(f"{what} exited before printing {marker!r} (code {process.wait(timeout=5)}): "
                             f"{error_tail(stderr)}")
        if marker in line:
            return line.strip()
    raise BenchError(f"{what} printed no {marker!r} within {START_TIMEOUT_S:.0f} s")


def listening_port(process: subprocess.Popen, what: str, stderr: IO[str]) -> int:
    line = wait_for_line(process, "listening on ", what, stderr)
    return int(line.rsplit(":", 1)[1])


def run_json(command: Sequence[str], what: str, timeout_s: float, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run a reporting process to its end; its last stdout line is a JSON object (``env`` adds to the environment)."""
    try:
        done = subprocess.run(list(command), check=False, capture_output=True, text=True, env={**_ENV, **(env or {})},
                              timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        raise BenchError(f"{what} did not finish within {timeout_s:.0f} s") from exc
    if done.returncode != 0 or not done.stdout.strip():
        raise BenchError(f"{what} failed (code {done.returncode}): {done.stderr.strip()[-500:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not isinstance(result, dict):
        raise BenchError(f"{what} printed {result!r}, not a JSON object")
    return result
