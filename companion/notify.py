"""systemd service notifications (``sd_notify``) without a dependency.

The service is started by ``deploy/systemd/companion.service`` with
``Type=notify`` and ``WatchdogSec=``; systemd then passes two things in the
environment:

``NOTIFY_SOCKET``
    Path of an ``AF_UNIX`` datagram socket, or ``@name`` for a socket in the
    abstract namespace (sent as a leading NUL byte).
``WATCHDOG_USEC`` (and ``WATCHDOG_PID``)
    The watchdog period in microseconds; ``WATCHDOG_PID``, when set, names the
    process that must send the keep-alives.

Each notification is one datagram of newline-separated ``KEY=VALUE`` lines
(``READY=1``, ``WATCHDOG=1``, ``STATUS=...``, ``STOPPING=1``), as in
sd_notify(3). Without ``NOTIFY_SOCKET`` (run by hand, in a container) every
method is a no-op. A send never raises and never blocks: the service's
supervise task considers a keep-alive every :meth:`~SystemdNotifier.watchdog_interval_s`
and sends it only when samples are being answered (:mod:`companion.progress`), and a
full or vanished socket must not stop it; failures are counted in
:attr:`SystemdNotifier.failures` instead.

Usage (the service)::

    notifier = SystemdNotifier()
    ...                                  # link up, first heartbeat seen
    notifier.ready(status="flying paper, eta0 8.3585e5")
    period_s = notifier.watchdog_interval_s()   # None: no watchdog wanted
    ...                                  # every period_s, while samples are answered:
    notifier.watchdog()
    ...
    notifier.stopping()
    notifier.close()

>>> SystemdNotifier(environ={}).ready()
False
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

__all__ = ["SystemdNotifier"]

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Send ``sd_notify`` messages to the socket named by ``NOTIFY_SOCKET``.

    Parameters
    ----------
    environ : mapping, optional
        Environment to read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and
        ``WATCHDOG_PID`` from (default :data:`os.environ`, read once here).
    pid : int, optional
        Process id compared with ``WATCHDOG_PID`` (default :func:`os.getpid`).

    Attributes
    ----------
    sent : int
        Datagrams delivered to the socket.
    failures : int
        Datagrams that could not be sent (socket gone, buffer full, ...).
    """

    def __init__(self, environ: Mapping[str, str] | None = None, *, pid: int | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address = _socket_address(env.get("NOTIFY_SOCKET", ""))
        self._watchdog_usec = _watchdog_usec(env, os.getpid() if pid is None else pid)
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failures = 0

    @property
    def enabled(self) -> bool:
        """True when a notify socket was given (the service runs under systemd)."""
        return self._address is not None

    def watchdog_interval_s(self) -> float | None:
        """Seconds between keep-alives: half of ``WATCHDOG_USEC`` (sd_watchdog_enabled(3)).

        None when the watchdog is off: ``WATCHDOG_USEC`` unset or invalid, or
        ``WATCHDOG_PID`` naming another process.
        """
        if self._watchdog_usec is None:
            return None
        return self._watchdog_usec / 2e6

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (plus ``STATUS=``): start-up is complete, the link is up."""
        lines = ["READY=1"]
        if status is not None:
            lines.append(_status_line(status))
        return self.notify(*lines)

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is answering (the caller decides, see companion.progress)."""
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        return self.notify("STOPPING=1")

    def notify(self, *lines: str) -> bool:
        """Send ``lines`` as one datagram; True if it was sent, False if disabled or failed."""
        if self._address is None:
            return False
        payload = "\n".join(lines).encode("utf-8", errors="replace")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, self._address)
        except OSError as exc:
            self.failures += 1
            # A failing socket is reported once, then counted: the loop calls this every period.
            if self.failures == 1:
                log.warning("systemd notification to %r failed: %s (further failures are only counted)",
                            self._printable_address(), exc)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Close the socket (a later notification opens a new one)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _printable_address(self) -> str:
        if isinstance(self._address, bytes):
            return "@" + self._address[1:].decode("utf-8", errors="replace")
        return str(self._address)

    def __repr__(self) -> str:
        where = self._printable_address() if self.enabled else "disabled"
        return f"SystemdNotifier({where}, watchdog_interval_s={self.watchdog_interval_s()})"


def _socket_address(value: str) -> str | bytes | None:
    """``NOTIFY_SOCKET`` -> address for ``sendto``; abstract ``@name`` -> b'\\0name'."""
    if not value:
        return None
    if value.startswith("@"):
        return b"\0" + value[1:].encode("utf-8")
    if value.startswith("/"):
        return value
    log.warning("NOTIFY_SOCKET=%r is neither an absolute path nor '@abstract': not notifying systemd", value)
    return None


def _watchdog_usec(env: Mapping[str, str], pid: int) -> int | None:
    usec_text = env.get("WATCHDOG_USEC", "")
    if not usec_text:
        return None
    pid_text = env.get("WATCHDOG_PID", "")
    if pid_text:
        try:
            if int(pid_text) != pid:
                return None
        except ValueError:
            return None
    try:
        usec = int(usec_text)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer: watchdog off", usec_text)
        return None
    return usec if usec > 0 else None


def _status_line(text: str) -> str:
    # A newline would start a new KEY=VALUE assignment: keep STATUS to one line.
    return "STATUS=" + " ".join(str(text).splitlines())
