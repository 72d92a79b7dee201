"""Shared fixtures: the installed console scripts and the real flight logs in tests/data."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def script(name: str) -> str:
    """Path of a console script installed beside the running interpreter."""
    path = BIN / name
    if not path.exists():
        pytest.fail(f"console script '{name}' is not installed in {BIN}: run the README's install step")
    return str(path)


@pytest.fixture
def run_cli():
    """Run an installed console script: run_cli("companion", "design", "paper", timeout=60)."""

    def run(name: str, *args: str, timeout: float = 120.0, cwd: Path | None = None, input: str | None = None):
        return subprocess.run([script(name), *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                              input=input)

    return run


@pytest.fixture(scope="session")
def flight_logs() -> Path:
    """Two real ArduCopter flights (provenance in tests/data/README.md)."""
    return REPO / "tests" / "data" / "flights"


class Processes:
    """Helpers for tests that start the programs as processes (stdout as text pipes)."""

    @staticmethod
    def wait_for_line(process: subprocess.Popen, marker: str, timeout_s: float = 30.0) -> str:
        """What follows ``marker`` in the first stdout line containing it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            if marker in line:
                return line.split(marker, 1)[1].strip()
        raise AssertionError(f"no '{marker}' from {process.args}")

    @staticmethod
    def stop(process: subprocess.Popen, timeout_s: float = 15.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; closes stdout; returns the exit code."""
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
        try:
            code = process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            code = process.wait(timeout=5)
        if process.stdout:
            process.stdout.close()
        return code


@pytest.fixture(scope="session")
def processes() -> Processes:
    return Processes()
