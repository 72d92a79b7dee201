"""A wedged companion is restarted by the watchdog: `companion run` under an emulated systemd.

systemd is not PID 1 on the machines that run this suite, so :class:`NotifySupervisor` plays
its part for one ``Type=notify`` unit with ``WatchdogSec=``, ``Restart=on-failure``, as the
man pages describe it. The companion (real process, real CLI) flies the real ``sitl-stub``
process over UDP on loopback; the stub's own log shows whether it is being commanded:
``fallback: no actuator commands ...`` when commands stop, ``offboard: actuator commands
resumed ...`` when they come back.
"""

from __future__ import annotations

import array
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

PYTHON = sys.executable
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
WATCHDOG_S = 1.0  # WatchdogSec= (the shipped unit says 2 s; 1 s keeps the test short)
FALLBACK = "fallback: no actuator commands"
RESUMED = "offboard: actuator commands resumed"

#: ``python -c`` program that runs the real companion CLI, plus a test hook: SIGUSR1 makes the
#: control loop drop every message unanswered (the stuck handler of test_link_faults), while
#: the process and its event loop keep running.
STUCK_ON_SIGUSR1 = """
import signal, sys
import companion.loop
from companion.cli import main

def stick(signum, frame):
    companion.loop.ControlLoop.handle = lambda *args, **kwargs: None

signal.signal(signal.SIGUSR1, stick)
sys.exit(main(sys.argv[1:]))
"""


@dataclass(frozen=True)
class Event:
    t_s: float  # time.monotonic()
    pid: int
    what: str  # started, READY, ignored, watchdog-timeout, start-timeout, SIGABRT, SIGKILL, exited, restart
    detail: str = ""


class NotifySupervisor:
    """Runs one command as systemd runs a ``Type=notify`` service with ``WatchdogSec=``,
    ``Restart=on-failure``, ``NotifyAccess=main``.

    The rules, each from the documentation:

    - sd_notify(3): ``NOTIFY_SOCKET`` in the service's environment names an ``AF_UNIX``
      datagram socket; each datagram is newline-separated ``KEY=VALUE`` lines (``READY=1``,
      ``WATCHDOG=1``, ``STATUS=``, ``STOPPING=1``). The sender's pid is taken from the kernel's
      ``SCM_CREDENTIALS`` (``SO_PASSCRED``), as systemd does.
    - systemd.service(5) ``NotifyAccess=main``: only datagrams from the main process count
      (a late datagram from a killed process is recorded as ``ignored``).
    - systemd.service(5) ``WatchdogSec=`` and sd_watchdog_enabled(3): the service gets
      ``WATCHDOG_USEC`` (the timeout in microseconds) and ``WATCHDOG_PID`` (the pid of the main
      process; set by ``sh -c 'WATCHDOG_PID=$$ exec ...'``, which keeps the pid). The watchdog
      is activated when start-up is complete (``READY=1``); if the time since ``READY=1`` or
      the last ``WATCHDOG=1`` exceeds ``WatchdogSec=``, the service fails (watchdog) and is
      sent ``WatchdogSignal=`` (systemd.kill(5), default ``SIGABRT``); systemd's kill code
      (``kill_and_sigcont``) follows a kill signal with ``SIGCONT`` so that a stopped process
      can act on it.
    - systemd.service(5) ``TimeoutAbortSec=``: a process still alive that long after the
      watchdog signal is sent ``SIGKILL``.
    - systemd.service(5) ``TimeoutStartSec=``: no ``READY=1`` in time fails the start:
      ``KillSignal=`` (``SIGTERM``), ``SIGKILL`` after ``TimeoutStopSec=``.
    - systemd.service(5) ``Restart=on-failure``: restart after a watchdog or start timeout,
      a non-zero exit code or a death by signal other than SIGHUP, SIGINT, SIGTERM, SIGPIPE;
      ``RestartSec=`` (default 100 ms) after the process is gone. Exit code 0: no restart.
    - ``stop()`` is ``systemctl stop``: ``SIGTERM`` (+ ``SIGCONT``), ``SIGKILL`` after
      ``TimeoutStopSec=``.

    Every step is an :class:`Event` in :attr:`events`; the supervisor runs in a thread.
    The processes' stdout and stderr go to ``start-N.log`` in ``log_dir``.
    """

    def __init__(self, argv: list[str], log_dir: Path, *, watchdog_s: float, start_timeout_s: float = 30.0,
                 abort_timeout_s: float = 2.0, stop_timeout_s: float = 5.0, restart_s: float = 0.1) -> None:
        self.argv = argv
        self.log_dir = log_dir
        self.watchdog_s = watchdog_s
        self.start_timeout_s = start_timeout_s
        self.abort_timeout_s = abort_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.restart_s = restart_s
        self.events: list[Event] = []
        self.watchdogs: dict[int, int] = {}  # WATCHDOG=1 accepted, per pid
        self.process: subprocess.Popen[bytes] | None = None
        self._changed = threading.Condition()
        self._stopping = threading.Event()
        self._address = log_dir / "notify.sock"
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(self._address))
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._thread = threading.Thread(target=self._run, name="supervisor", daemon=True)

    # --- the test's side -------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join(self.stop_timeout_s + 10.0)
        self._socket.close()

    def wait_for(self, match: Callable[[Event], bool], timeout_s: float, after: int = 0) -> Event:
        """The first event from index ``after`` on that ``match``es; fails after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for event in self.events[after:]:
                    if match(event):
                        return event
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    raise AssertionError(f"no such event within {timeout_s} s: {self.events}")
                self._changed.wait(left)

    # --- systemd's side --------------------------------------------------------------------

    def _record(self, pid: int, what: str, detail: str = "") -> None:
        with self._changed:
            self.events.append(Event(time.monotonic(), pid, what, detail))
            self._changed.notify_all()

    def _run(self) -> None:
        starts = 0
        while not self._stopping.is_set():
            starts += 1
            failed = self._run_once(starts)
            if self._stopping.is_set() or not failed:
                break
            self._stopping.wait(self.restart_s)  # RestartSec=
            self._record(0, "restart")

    def _run_once(self, number: int) -> bool:
        """One start of the service; True if it failed (and is to be restarted)."""
        env = {**ENV, "NOTIFY_SOCKET": str(self._address), "WATCHDOG_USEC": str(round(self.watchdog_s * 1e6))}
        with open(self.log_dir / f"start-{number}.log", "wb") as log:
            process = subprocess.Popen(["sh", "-c", 'WATCHDOG_PID=$$ exec "$@"', "sh", *self.argv], env=env,
                                       stdout=log, stderr=subprocess.STDOUT, cwd=self.log_dir)
        self.process = process
        self._record(process.pid, "started")
        ready = False
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            if self._stopping.is_set():
                self._kill(process, signal.SIGTERM, self.stop_timeout_s)
                return False
            code = process.poll()
            if code is not None:
                self._record(process.pid, "exited", str(code))
                return code not in (0, -signal.SIGHUP, -signal.SIGINT, -signal.SIGTERM, -signal.SIGPIPE)
            now = time.monotonic()
            if now > deadline:
                if ready:
                    self._record(process.pid, "watchdog-timeout", f"{now - deadline + self.watchdog_s:.3f} s")
                    self._kill(process, signal.SIGABRT, self.abort_timeout_s)
                else:
                    self._record(process.pid, "start-timeout")
                    self._kill(process, signal.SIGTERM, self.stop_timeout_s)
                return True
            for pid, lines in self._receive(min(deadline - now, 0.02)):
                if pid != process.pid:
                    self._record(pid, "ignored", " ".join(lines))
                    continue
                if "READY=1" in lines and not ready:
                    ready = True
                    deadline = time.monotonic() + self.watchdog_s
                    self._record(pid, "READY")
                if "WATCHDOG=1" in lines and ready:
                    deadline = time.monotonic() + self.watchdog_s
                    self.watchdogs[pid] = self.watchdogs.get(pid, 0) + 1

    def _receive(self, timeout_s: float) -> list[tuple[int, list[str]]]:
        """Datagrams that arrive within ``timeout_s``, each as (sender pid, lines)."""
        self._socket.settimeout(max(timeout_s, 0.001))
        received = []
        with contextlib.suppress(TimeoutError):
            while True:
                data, ancillary, _, _ = self._socket.recvmsg(4096, socket.CMSG_SPACE(3 * 4))
                pid = 0
                for level, kind, payload in ancillary:
                    if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                        pid = array.array("i", payload[:12])[0]  # struct ucred {pid, uid, gid}
                received.append((pid, data.decode("utf-8", "replace").split("\n")))
                self._socket.settimeout(0.0001)  # take what is queued, then return
        return received

    def _kill(self, process: subprocess.Popen[bytes], sig: signal.Signals, timeout_s: float) -> None:
        """``sig`` and SIGCONT; SIGKILL if the process still lives after ``timeout_s``."""
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(sig)
            process.send_signal(signal.SIGCONT)
        self._record(process.pid, sig.name)
        try:
            code = process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            self._record(process.pid, "SIGKILL")
            code = process.wait(5.0)
        self._record(process.pid, "exited", str(code))


class StubLog:
    """``sitl-stub`` as a process, its stderr lines timestamped by a reader thread."""

    def __init__(self, scenario: str, duration_s: float) -> None:
        self.process = subprocess.Popen(
            [PYTHON, "-m", "sitl_stub", "--scenario", scenario, "--connect", "udpin://127.0.0.1:0",
             "--duration", str(duration_s), "--log-level", "INFO"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        found = re.search(r"listening on udpin://127\.0\.0\.1:(\d+)", line)
        assert found, f"sitl-stub said {line!r}"
        self.port = int(found.group(1))
        self.lines: list[tuple[float, str]] = []
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            with self._changed:
                self.lines.append((time.monotonic(), line.rstrip()))
                self._changed.notify_all()

    def wait_for(self, text: str, timeout_s: float, after_s: float = 0.0) -> float:
        """Time of the first line containing ``text`` logged after ``after_s``."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for t_s, line in self.lines:
                    if t_s > after_s and text in line:
                        return t_s
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"sitl-stub logged no {text!r} within {timeout_s} s: "
                                         f"{[line for _, line in self.lines][-20:]}")
                self._changed.wait(left)

    def count(self, text: str, after_s: float) -> int:
        with self._changed:
            return sum(1 for t_s, line in self.lines if t_s > after_s and text in line)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
        try:
            self.process.wait(10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5.0)
        self._reader.join(5.0)
        for pipe in (self.process.stdout, self.process.stderr):
            if pipe is not None:
                pipe.close()


@contextlib.contextmanager
def companion_under_supervisor(tmp_path: Path, *, stuck_on_sigusr1: bool = False):
    """(stub, supervisor) with the companion READY and commanding the stub: the installed
    ``companion`` script, or the same CLI with the SIGUSR1 hook."""
    stub = StubLog("sine", duration_s=50.0)
    stub.wait_for(FALLBACK, 10.0)  # no commands yet: the stub flies on its own controller
    program = [PYTHON, "-c", STUCK_ON_SIGUSR1] if stuck_on_sigusr1 else [str(Path(PYTHON).parent / "companion")]
    supervisor = NotifySupervisor(
        [*program, "run", "--scenario", "sine", "--connect", f"udpout://127.0.0.1:{stub.port}", "--duration", "60"],
        tmp_path, watchdog_s=WATCHDOG_S)
    supervisor.start()
    try:
        supervisor.wait_for(lambda e: e.what == "READY", 30.0)
        stub.wait_for(RESUMED, 10.0)  # the first command from the companion
        yield stub, supervisor
    finally:
        supervisor.stop()
        stub.stop()


def show(supervisor: NotifySupervisor, t0_s: float) -> str:
    return "; ".join(f"{e.t_s - t0_s:+.3f} s pid {e.pid} {e.what} {e.detail}".strip() for e in supervisor.events)


@pytest.mark.slow
@pytest.mark.timeout(90)
@pytest.mark.parametrize("wedge", ["SIGSTOP", "stuck control path"])
def test_a_wedged_companion_is_killed_by_the_watchdog_and_restarted(tmp_path: Path, wedge: str) -> None:
    with companion_under_supervisor(tmp_path, stuck_on_sigusr1=wedge != "SIGSTOP") as (stub, supervisor):
        first = supervisor.process
        assert first is not None
        mark = len(supervisor.events)
        wedged_s = time.monotonic()
        first.send_signal(signal.SIGSTOP if wedge == "SIGSTOP" else signal.SIGUSR1)
        timeout = supervisor.wait_for(lambda e: e.what == "watchdog-timeout", 10.0, after=mark)
        killed = supervisor.wait_for(lambda e: e.what == "exited", 10.0, after=mark)
        ready = supervisor.wait_for(lambda e: e.what == "READY", 30.0, after=mark)
        answered_s = stub.wait_for(RESUMED, 10.0, after_s=ready.t_s - 0.5)
        print(f"{wedge}: {show(supervisor, wedged_s)}; stub commanded again {answered_s - wedged_s:+.3f} s")
        print(f"{wedge}: wedge -> watchdog timeout {timeout.t_s - wedged_s:.3f} s, -> dead "
              f"{killed.t_s - wedged_s:.3f} s, -> READY of the new process {ready.t_s - wedged_s:.3f} s, "
              f"-> its first command at the stub {answered_s - wedged_s:.3f} s")
        # The old process missed the watchdog, got SIGABRT and died of it (SIGKILL not needed).
        assert timeout.pid == first.pid
        what = [e.what for e in supervisor.events[mark:] if e.pid == first.pid]
        assert what[:3] == ["watchdog-timeout", "SIGABRT", "exited"]
        assert killed.detail == str(-signal.SIGABRT)
        # ... no earlier than WatchdogSec after its last feed: at least WatchdogSec minus the
        # half-period feed interval after the wedge.
        assert timeout.t_s - wedged_s >= WATCHDOG_S / 2
        # A new process (restart), READY, and the stub is commanded again after it had fallen back.
        assert ready.pid != first.pid and ready.pid == supervisor.process.pid
        assert stub.count(FALLBACK, after_s=wedged_s) >= 1
        assert answered_s > ready.t_s - 0.5
        assert [e.what for e in supervisor.events].count("restart") == 1
    if wedge != "SIGSTOP":  # a running process says why it stopped feeding
        assert "control path stuck" in (tmp_path / "start-1.log").read_text()


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_a_healthy_companion_is_never_killed(tmp_path: Path) -> None:
    with companion_under_supervisor(tmp_path) as (stub, supervisor):
        since_s = time.monotonic()
        pid = supervisor.process.pid if supervisor.process else 0
        fed_before = supervisor.watchdogs.get(pid, 0)
        with pytest.raises(AssertionError, match="no such event"):  # observe as long as a wedged run takes
            supervisor.wait_for(lambda e: e.what not in ("started", "READY"), 8.0)
        fed = supervisor.watchdogs.get(pid, 0) - fed_before
        print(f"healthy: {show(supervisor, since_s)}; {fed} WATCHDOG=1 in 8 s")
        assert [e.what for e in supervisor.events] == ["started", "READY"]
        assert stub.count(FALLBACK, after_s=since_s) == 0
        assert fed >= 8.0 / WATCHDOG_S - 1  # at least once per WatchdogSec (every half of it, in fact)


#: A service that says READY=1 (through companion.notify, so WATCHDOG_PID must name it), never
#: feeds the watchdog and ignores SIGABRT: only SIGKILL ends it.
DEAF_TO_SIGABRT = """
import signal, time
from companion.notify import SystemdNotifier
signal.signal(signal.SIGABRT, signal.SIG_IGN)
notifier = SystemdNotifier()
assert notifier.watchdog_interval_s() is not None, "WATCHDOG_PID/WATCHDOG_USEC not for this process"
notifier.ready()
deadline = time.monotonic() + 30.0
while time.monotonic() < deadline:
    signal.pause()
"""


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_the_supervisor_sends_sigkill_after_the_abort_timeout_and_restarts(tmp_path: Path) -> None:
    supervisor = NotifySupervisor([PYTHON, "-c", DEAF_TO_SIGABRT], tmp_path, watchdog_s=0.5, abort_timeout_s=0.5)
    supervisor.start()
    try:
        second = supervisor.wait_for(lambda e: e.what == "started" and e.pid != supervisor.events[0].pid, 30.0)
    finally:
        supervisor.stop()
    first = supervisor.events[0].pid
    events = [e for e in supervisor.events if e.pid == first]
    print(show(supervisor, events[0].t_s))
    assert [e.what for e in events] == ["started", "READY", "watchdog-timeout", "SIGABRT", "SIGKILL", "exited"]
    assert events[-1].detail == str(-signal.SIGKILL)
    by_name = {e.what: e.t_s for e in events}
    # Never earlier than the configured times (later only by scheduling).
    assert by_name["watchdog-timeout"] - by_name["READY"] >= 0.5  # WatchdogSec
    assert by_name["SIGKILL"] - by_name["SIGABRT"] >= 0.5  # TimeoutAbortSec
    assert second.t_s - by_name["exited"] >= 0.1  # RestartSec
