"""Shared fixtures: the installed console scripts, MAVProxy and the real flight logs in tests/data."""

import compileall
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
#: The packages the tests' processes import from the working tree (``python -m companion`` from the repository).
PACKAGES = ("mixers", "mavio", "companion", "sitl_stub", "ddsio", "benchmarks")


def pytest_configure(config: pytest.Config) -> None:
    """Where Python may not write bytecode (``PYTHONDONTWRITEBYTECODE``, as on our CI machines), every process
    a test starts compiled the working tree from source: about 0.3 s of each ``python -m companion`` start
    (0.9 against 0.6 s for ``companion run --help``). Compile the tree once per session; the caches this
    creates are removed at its end, so that the tree stays as the user keeps it. (A session-wide
    ``PYTHONPYCACHEPREFIX`` would instead send numpy's, scipy's and pymavlink's bytecode lookups there too, and
    they would compile from source in every process: measured twice as slow.)"""
    if hasattr(config, "workerinput") or not sys.dont_write_bytecode:
        return
    roots = [REPO / package for package in PACKAGES]
    created = [folder for root in roots for folder in (root, *root.rglob("*"))
               if folder.is_dir() and folder.name != "__pycache__" and not (folder / "__pycache__").exists()]
    config.add_cleanup(lambda: [shutil.rmtree(folder / "__pycache__", ignore_errors=True) for folder in created])
    for root in roots:
        compileall.compile_dir(root, quiet=1)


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


MAVPROXY = BIN / "mavproxy.py"


@pytest.fixture(scope="session")
def mavproxy() -> list[str]:
    """The command that starts MAVProxy; fails at once, before any other fixture, if it is missing.

    Session-scoped so that pytest sets it up before module fixtures such as a demo flight.
    """
    if not MAVPROXY.exists():
        pytest.fail(f"MAVProxy is not installed in {BIN}: run the README's test command "
                    f"(it installs MAVProxy with --no-deps)")
    return [sys.executable, str(MAVPROXY)]


def _udp_ports_bound() -> set[int]:
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        ports.update(int(line.split()[1].rsplit(":", 1)[1], 16) for line in lines)
    return ports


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
    def wait_for_udp_port(process: subprocess.Popen, port: int, timeout_s: float = 20.0) -> None:
        """Return once some socket is bound to UDP ``port`` (Linux /proc/net/udp), without touching it.

        For peers that print nothing when their socket is up (MAVProxy's master); fails at once if
        ``process`` exits first.
        """
        deadline = time.monotonic() + timeout_s
        while port not in _udp_ports_bound():
            if process.poll() is not None:
                pytest.fail(f"{process.args} exited with {process.returncode} before binding UDP port {port}")
            if time.monotonic() > deadline:
                pytest.fail(f"{process.args} did not bind UDP port {port} within {timeout_s:g} s")
            time.sleep(0.02)  # polling the kernel's socket table, not waiting a guessed time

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
