"""companion.notify against a fake systemd: a datagram socket bound in tmp_path or the abstract namespace."""

import os
import socket
import uuid

import pytest

from companion.notify import SystemdNotifier

pytestmark = pytest.mark.timeout(30)


def _receive(sock: socket.socket) -> list[str]:
    """One datagram from the fake notify socket, split into its KEY=VALUE lines."""
    sock.settimeout(5.0)
    return sock.recv(4096).decode("utf-8").split("\n")


@pytest.fixture
def path_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    yield sock, str(path)
    sock.close()


@pytest.fixture
def abstract_socket():
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    name = f"companion-test-{uuid.uuid4().hex}"
    sock.bind(b"\0" + name.encode())
    yield sock, "@" + name
    sock.close()


@pytest.mark.parametrize("which", ["path_socket", "abstract_socket"])
def test_messages_reach_the_socket(which, request):
    sock, address = request.getfixturevalue(which)
    with SystemdNotifier({"NOTIFY_SOCKET": address}) as notifier:
        assert notifier.enabled
        assert notifier.ready() is True
        assert _receive(sock) == ["READY=1"]
        assert notifier.ready(status="link up, eta0 8.3585e5") is True
        assert _receive(sock) == ["READY=1", "STATUS=link up, eta0 8.3585e5"]
        assert notifier.watchdog() is True
        assert _receive(sock) == ["WATCHDOG=1"]
        assert notifier.stopping() is True
        assert _receive(sock) == ["STOPPING=1"]
        assert (notifier.sent, notifier.failures) == (4, 0)


def test_status_stays_on_one_line(path_socket):
    sock, address = path_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
    notifier.ready(status="first\nWATCHDOG=1")
    # A newline in the text must not smuggle in a second assignment.
    assert _receive(sock) == ["READY=1", "STATUS=first WATCHDOG=1"]
    notifier.close()


def test_environment_is_read_from_os_environ_by_default(path_socket, monkeypatch):
    sock, address = path_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    notifier = SystemdNotifier()
    assert notifier.watchdog_interval_s() == pytest.approx(1.0, rel=0, abs=1e-12)
    assert notifier.watchdog()
    assert _receive(sock) == ["WATCHDOG=1"]
    notifier.close()


def test_no_op_without_notify_socket(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    notifier = SystemdNotifier()
    assert not notifier.enabled
    assert [notifier.ready("x"), notifier.watchdog(), notifier.stopping()] == [False] * 3
    # Disabled is not a failure: nothing was attempted.
    assert (notifier.sent, notifier.failures) == (0, 0)
    assert notifier.watchdog_interval_s() is None


def test_relative_socket_path_disables_notifications():
    notifier = SystemdNotifier({"NOTIFY_SOCKET": "relative/notify.sock"})
    assert not notifier.enabled
    assert notifier.ready() is False


def test_send_failure_is_counted_not_raised(tmp_path):
    missing = tmp_path / "gone.sock"
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(missing)})
    assert notifier.enabled
    assert notifier.ready() is False
    assert notifier.watchdog() is False
    assert (notifier.sent, notifier.failures) == (0, 2)
    notifier.close()


def test_socket_going_away_mid_run(path_socket):
    sock, address = path_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
    assert notifier.watchdog()
    _receive(sock)
    sock.close()
    os.unlink(address)
    assert notifier.watchdog() is False
    assert (notifier.sent, notifier.failures) == (1, 1)
    notifier.close()


def test_full_socket_does_not_block(path_socket):
    _, address = path_socket
    notifier = SystemdNotifier({"NOTIFY_SOCKET": address})
    # Nobody reads: the receive queue fills and a blocking socket would hang here
    # (the test's timeout catches that); a non-blocking one fails and counts.
    results = [notifier.watchdog() for _ in range(5000)]
    assert notifier.sent + notifier.failures == 5000
    assert notifier.failures > 0, "the receive queue never filled; raise the count"
    assert results.count(True) == notifier.sent
    notifier.close()


@pytest.mark.parametrize(
    ("env", "expected_s"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "2000000"}, 1.0),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}, 0.25),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),  # another process's watchdog
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "two seconds"}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "not-a-pid"}, None),
    ],
)
def test_watchdog_interval_is_half_of_watchdog_usec(env, expected_s):
    notifier = SystemdNotifier(env, pid=4242)
    if expected_s is None:
        assert notifier.watchdog_interval_s() is None
    else:
        assert notifier.watchdog_interval_s() == pytest.approx(expected_s, rel=0, abs=1e-12)
