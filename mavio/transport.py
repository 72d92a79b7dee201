"""Asyncio MAVLink endpoints: links that move raw bytes.

A :class:`Link` moves raw bytes; it never parses MAVLink.  Received bytes are
handed synchronously to the ``on_bytes(data, source)`` callback from inside the
transport's receive path, so a caller can parse and answer (``link.send``)
without a task switch: a 1 kHz control loop replies from inside
``datagram_received``.  ``send`` never blocks and nothing queues without
bound: packets that cannot be sent are dropped and counted.

``source`` keys passed to ``on_bytes``:

* UDP: the sender's socket address as reported by the OS, ``(host, port)``
  for IPv4 and ``(host, port, flowinfo, scope_id)`` for IPv6;
* TCP: an ``int`` connection id, unique per accepted/opened connection;
* serial: the device path.

Parsing and encoding live in :mod:`mavio.codec`.

Answer polling (UDP links)
--------------------------
A lockstep peer (``sitl-stub --lockstep``) sends its next datagram only after it
received our answer, a few tens of microseconds later; sleeping in the event loop until
it comes costs a process wake-up per step, which is most of a lockstep step. So after
its receiver answered a datagram, a UDP link may spin until the next datagram is waiting
in its socket (a non-blocking ``recv`` with ``MSG_PEEK`` in a loop, which leaves the
datagram where it is) and then return: the event loop finds the socket readable at once,
without sleeping, runs what became ready (tasks, timers, signals) and delivers the
datagram as always. Nothing is read outside the event loop, so order, counters, ``close``
and the companion's reconnect handling are those of a link that does not poll. The rule
(:class:`AnswerPoll`, :attr:`Link.answer_poll`):

* an *answer* is any ``send`` that reached the peer from inside ``on_bytes``; an
  answered datagram is *quick* if it arrived at most ``peer_gap_s`` after our previous
  answer left (the peer answered us at once, as a lockstep peer does);
* the link spins after an answer once ``quick_answers`` answered datagrams in a row were
  quick. The default :data:`ADAPTIVE_POLL` has ``peer_gap_s`` = 250 us and
  ``quick_answers`` = 2: a real-time stream at up to 1 kHz arrives a period after the
  previous sample, about ``1 ms - latency`` after our answer, so it is not polled and its
  CPU use does not change (one sample bunched after a late one is not enough either);
  :data:`LOCKSTEP_POLL` (``peer_gap_s = inf``, ``quick_answers`` = 1) spins after every
  answer;
* a datagram that is not answered (a status message the peer sends along) but arrives
  inside such an exchange, within ``peer_gap_s`` of our answer, is followed by a spin too:
  the datagram to answer is still to come;
* the spins after one answer last at most ``spin_s`` (250 us adaptive, 1 ms lockstep) in
  all, then the event loop waits as before; between checks a spin yields the core
  (``sched_yield``), because on a busy machine the peer may be waiting for this very core.
  A spin ends at once when the link is closing or its transport is lost;
* arrival is timed when the receiver gets the datagram, so samples that queued up while
  the receiver itself stalled look quick: a steady stream then costs at most one
  ``spin_s`` per stall of two periods or more (measured at 1 kHz on a loaded machine:
  7 to 15 spins in 4200 samples, under 0.1 % of a core).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, cast

import serial

from mavio.errors import LinkClosedError, LinkConfigError
from mavio.url import LinkAddress, parse_url

__all__ = [
    "ADAPTIVE_POLL",
    "LOCKSTEP_POLL",
    "WRITE_BUFFER_LIMIT_BYTES",
    "AnswerPoll",
    "Link",
    "Receiver",
    "open_link",
]

_log = logging.getLogger(__name__)

#: Per-destination bytes a socket transport may buffer before packets are dropped.
WRITE_BUFFER_LIMIT_BYTES = 256 * 1024
_SERIAL_READ_CHUNK_BYTES = 4096

Receiver = Callable[[bytes, object], None]


def _no_yield() -> None:
    """Where the OS has no ``sched_yield`` (Windows, macOS) a spin simply keeps the core."""


_sched_yield: Callable[[], None] = getattr(os, "sched_yield", _no_yield)


@dataclass(frozen=True, slots=True)
class AnswerPoll:
    """When a UDP link spins for the next datagram after answering (see "Answer polling" above).

    Attributes
    ----------
    peer_gap_s : float
        An answered datagram is quick if it arrived at most this long (s) after our previous
        answer; ``math.inf``: every one is.
    quick_answers : int
        Quick answered datagrams in a row before the link spins (at least 1).
    spin_s : float
        Longest one spin waits for the next datagram (s).
    """

    peer_gap_s: float
    quick_answers: int
    spin_s: float

    def __post_init__(self) -> None:
        if not (isinstance(self.quick_answers, int) and self.quick_answers >= 1):
            raise LinkConfigError(f"answer poll quick_answers: expected an integer >= 1, found {self.quick_answers!r}")
        for name in ("peer_gap_s", "spin_s"):
            value = getattr(self, name)
            if not value >= 0.0:  # NaN fails too
                raise LinkConfigError(f"answer poll {name}: expected a number >= 0, found {value!r}")
        if not math.isfinite(self.spin_s):
            raise LinkConfigError(f"answer poll spin_s: a spin must be bounded, found {self.spin_s!r}")


#: Default of UDP links: poll only a peer that answers within 250 us (not a steady stream at <= 1 kHz).
ADAPTIVE_POLL = AnswerPoll(peer_gap_s=250e-6, quick_answers=2, spin_s=250e-6)
#: For a side that has nothing to do until the peer answers (the lockstep stub): spin after every answer.
LOCKSTEP_POLL = AnswerPoll(peer_gap_s=math.inf, quick_answers=1, spin_s=1e-3)


def _discard(data: bytes, source: object) -> None:
    """Default receiver: drop received bytes (saves a ``None`` check per packet)."""


class Link:
    """An open MAVLink byte link; create it with :func:`open_link`.

    Attributes
    ----------
    address : LinkAddress
        What the link was opened on.
    bytes_in, bytes_out : int
        Bytes received, and bytes accepted for sending (once per destination).
    packets_out : int
        ``send`` calls that reached at least one destination.
    dropped_no_peer : int
        ``send`` calls dropped because there was no destination (udpin before
        any datagram, tcpin without clients, connection or device lost).
    dropped_backpressure : int
        Packets (per destination) dropped because the OS/transport could not
        take them without unbounded buffering.
    """

    def __init__(self, address: LinkAddress, on_bytes: Receiver | None) -> None:
        self.address = address
        #: UDP: each received chunk holds whole packets (pass to ``MavlinkCodec.parse(datagram=...)``).
        self.datagrams = address.scheme in ("udpin", "udpout")
        self.bytes_in = 0
        self.bytes_out = 0
        self.packets_out = 0
        self.dropped_no_peer = 0
        self.dropped_backpressure = 0
        self._receiver: Receiver = on_bytes or _discard
        self._closing = False
        self._closed_event = asyncio.Event()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"<{type(self).__name__} {self.address} {state} peer={self.peer!r}>"

    def set_receiver(self, on_bytes: Receiver | None) -> None:
        """Set or replace the ``on_bytes(data, source)`` callback (``None`` discards)."""
        self._receiver = on_bytes or _discard

    def send(self, data: bytes) -> None:
        """Write one encoded packet to the current destination(s) without blocking.

        Raises
        ------
        LinkClosedError
            If :meth:`close` was called.
        """
        raise NotImplementedError

    @property
    def peer(self) -> object | None:
        """Current destination: socket address (UDP, TCP client), tuple of
        connection ids (tcpin), device path (serial), or ``None`` if there is none."""
        return None

    @property
    def locked(self) -> bool:
        """Whether the destination can no longer change (see :meth:`lock_peer`)."""
        return False

    def lock_peer(self, source: object | None) -> None:
        """Send only to ``source`` from now on (udpin links only); ``None``: to nobody
        until the next ``lock_peer`` (instead of to whoever sent last).

        Raises
        ------
        LinkConfigError
            If the link is not a ``udpin`` link.
        """
        raise LinkConfigError(f"lock_peer needs a udpin link, not {self.address.scheme!r} ({self.address})")

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Bound ``(host, port)`` of a socket link (``None`` for serial)."""
        return None

    @property
    def answer_poll(self) -> AnswerPoll | None:
        """When the link busy-polls after answering (UDP links; ``None``: never, see the module docstring)."""
        return None

    @answer_poll.setter
    def answer_poll(self, policy: AnswerPoll | None) -> None:
        if policy is not None:
            raise LinkConfigError(f"answer polling needs a UDP link, not {self.address.scheme!r} ({self.address})")

    @property
    def closed(self) -> bool:
        """True once the link was closed or its connection/device was lost."""
        return self._closed_event.is_set()

    async def wait_closed(self) -> None:
        """Wait until :attr:`closed` becomes true."""
        await self._closed_event.wait()

    async def close(self) -> None:
        """Release the OS resources; further ``send`` calls raise :class:`LinkClosedError`."""
        if self._closing:
            await self._closed_event.wait()
            return
        self._closing = True
        await self._close_resources()
        self._closed_event.set()
        _log.info("closed %s", self.address)

    async def _close_resources(self) -> None:
        raise NotImplementedError

    def _closed_error(self) -> LinkClosedError:
        return LinkClosedError(f"link {self.address} is closed")

    async def __aenter__(self) -> Link:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()


def _shut(transport: asyncio.WriteTransport | asyncio.DatagramTransport) -> None:
    """Close a transport now: a graceful close would wait for a peer that
    may never read its buffered data."""
    # asyncio's and uvloop's datagram transports have get_write_buffer_size();
    # typeshed declares it on WriteTransport only.
    if cast(asyncio.WriteTransport, transport).get_write_buffer_size():
        transport.abort()
    else:
        transport.close()


# --------------------------------------------------------------------- UDP


class _UdpProtocol(asyncio.DatagramProtocol):
    """Feeds datagrams straight into the owning link (kept minimal: hot path)."""

    def __init__(self, link: _UdpLink) -> None:
        self.link = link
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP errors (e.g. peer not listening yet) are normal on UDP; the next
        # datagram simply tries again.
        pass

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._transport = None
        self.link._release_poll_socket()
        self.link._closed_event.set()
        self.lost.set_result(None)


class _UdpLink(Link):
    """udpin (learn/lock the peer) or udpout (fixed peer) endpoint.

    Attributes (besides :class:`Link`'s)
    ------------------------------------
    spins : int
        Answer polls started (see the module docstring).
    spin_hits : int
        Spins that saw the next datagram arrive (the rest waited ``spin_s`` in vain).
    """

    def __init__(self, address: LinkAddress, on_bytes: Receiver | None) -> None:
        super().__init__(address, on_bytes)
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _UdpProtocol | None = None
        self._peer: tuple | None = None
        # udpout never learns its destination from received datagrams.
        self._locked = address.scheme == "udpout"
        self._local: tuple[str, int] | None = None
        self._answer_poll: AnswerPoll | None = ADAPTIVE_POLL
        # A duplicate of the transport's socket, only ever peeked at (the event loop reads).
        self._poll_socket: socket.socket | None = None
        self._answered_s = -math.inf
        self._quick_in_a_row = 0
        self.spins = 0
        self.spin_hits = 0

    async def _open(self, loop: asyncio.AbstractEventLoop) -> None:
        host, port = self.address.host, self.address.port
        if self.address.scheme == "udpin":
            kwargs: dict[str, Any] = {"local_addr": (host, port)}
        else:
            infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
            family, _, _, _, self._peer = infos[0]
            wildcard = "::" if family == socket.AF_INET6 else "0.0.0.0"
            # Unconnected socket: no ICMP "refused" errors while the peer is down.
            kwargs = {"local_addr": (wildcard, 0), "family": family}
        self._transport, self._protocol = await loop.create_datagram_endpoint(
            lambda: _UdpProtocol(self), **kwargs
        )
        self._local = self._transport.get_extra_info("sockname")[:2]
        try:
            # The loop made the socket non-blocking; the duplicate shares that file status.
            self._poll_socket = socket.socket(fileno=os.dup(self._transport.get_extra_info("socket").fileno()))
            self._poll_socket.setblocking(False)
        except OSError as exc:  # e.g. Windows, where a socket is no file descriptor
            _log.info("%s: no answer polling (%s)", self.address, exc)

    def _release_poll_socket(self) -> None:
        if self._poll_socket is not None:
            self._poll_socket.close()
            self._poll_socket = None

    def _on_datagram(self, data: bytes, addr: tuple) -> None:
        arrived_s = time.perf_counter()
        self.bytes_in += len(data)
        if not self._locked:
            self._peer = addr
        sent_before = self.packets_out
        self._receiver(data, addr)
        if self.packets_out != sent_before:
            if self._count_answer(arrived_s):
                self._spin()
        elif self._between_quick_answers(arrived_s):
            self._spin()  # a by-product of the exchange (a status message): the answered one is still to come

    def _between_quick_answers(self, arrived_s: float) -> bool:
        """Whether an unanswered datagram came inside a polled exchange, within ``peer_gap_s`` of our answer."""
        policy = self._answer_poll
        return (policy is not None and self._quick_in_a_row >= policy.quick_answers
                and arrived_s - self._answered_s <= policy.peer_gap_s)

    def _count_answer(self, arrived_s: float) -> bool:
        """Note an answer to a datagram that arrived at ``arrived_s``; True if the rule says spin."""
        answered_before_s, self._answered_s = self._answered_s, time.perf_counter()
        policy = self._answer_poll
        if policy is None:
            return False
        self._quick_in_a_row = self._quick_in_a_row + 1 if arrived_s - answered_before_s <= policy.peer_gap_s else 0
        return self._quick_in_a_row >= policy.quick_answers

    def _spin(self) -> None:
        """Wait, bounded by the policy's ``spin_s``, until a datagram is waiting in the socket."""
        sock, policy = self._poll_socket, self._answer_poll
        if sock is None or policy is None:
            return
        self.spins += 1
        now = time.perf_counter
        deadline_s = self._answered_s + policy.spin_s
        while not self._closing and self._transport is not None:
            try:
                sock.recv(1, socket.MSG_PEEK)
            except BlockingIOError:
                if now() > deadline_s:
                    return
                # Give the core to the peer if it waits for one: on a busy machine it may share ours.
                _sched_yield()
                continue
            except OSError:
                return  # e.g. a pending ICMP error, which UDP links ignore anyway (error_received)
            self.spin_hits += 1
            return

    @property
    def answer_poll(self) -> AnswerPoll | None:
        return self._answer_poll

    @answer_poll.setter
    def answer_poll(self, policy: AnswerPoll | None) -> None:
        self._answer_poll = policy

    def send(self, data: bytes) -> None:
        if self._closing:
            raise self._closed_error()
        peer = self._peer
        transport = self._transport
        if peer is None or transport is None:
            self.dropped_no_peer += 1
            return
        if cast(asyncio.WriteTransport, transport).get_write_buffer_size() > WRITE_BUFFER_LIMIT_BYTES:  # see _shut
            self.dropped_backpressure += 1
            return
        transport.sendto(data, peer)
        self.packets_out += 1
        self.bytes_out += len(data)

    @property
    def peer(self) -> tuple | None:
        return self._peer

    @property
    def locked(self) -> bool:
        return self._locked

    def lock_peer(self, source: object | None) -> None:
        if self.address.scheme != "udpin":
            super().lock_peer(source)  # raises: udpout's destination is fixed
        self._peer = cast(tuple | None, source)
        self._locked = True
        _log.info("%s: peer locked to %s", self.address, source)

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._local

    async def _close_resources(self) -> None:
        if self._transport is not None and self._protocol is not None:
            _shut(self._transport)
            await self._protocol.lost
        self._release_poll_socket()
        _log.info("%s: %d answer polls, %d saw the next datagram arrive", self.address, self.spins, self.spin_hits)


# --------------------------------------------------------------------- TCP


class _StreamProtocol(asyncio.Protocol):
    """One TCP connection of a client or server link."""

    def __init__(self, link: _TcpLink, conn_id: int) -> None:
        self.link = link
        self.conn_id = conn_id
        self.transport: asyncio.Transport  # set by connection_made, before any use
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        self.link._on_connect(self)

    def data_received(self, data: bytes) -> None:
        link = self.link
        link.bytes_in += len(data)
        link._receiver(data, self.conn_id)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._on_disconnect(self, exc)
        self.lost.set_result(None)


class _TcpLink(Link):
    """tcp client (one connection) or tcpin server (any number of clients)."""

    def __init__(self, address: LinkAddress, on_bytes: Receiver | None) -> None:
        super().__init__(address, on_bytes)
        self._connections: dict[int, _StreamProtocol] = {}
        self._transports: list[asyncio.Transport] = []  # snapshot for the send loop
        self._server: asyncio.Server | None = None
        self._ids = itertools.count(1)
        self._local: tuple[str, int] | None = None

    async def _open(self, loop: asyncio.AbstractEventLoop) -> None:
        host, port = self.address.host, self.address.port
        if self.address.scheme == "tcp":
            transport, _ = await loop.create_connection(lambda: _StreamProtocol(self, next(self._ids)), host, port)
            self._local = transport.get_extra_info("sockname")[:2]
            if transport.get_extra_info("sockname") == transport.get_extra_info("peername"):
                # TCP simultaneous open: with no listener on a local port in the ephemeral range,
                # a retry can pick that very port as its source and connect to itself.
                transport.abort()
                raise ConnectionRefusedError(f"{self.address}: connected to itself (no listener)")
        else:
            self._server = await loop.create_server(lambda: _StreamProtocol(self, next(self._ids)), host, port)
            self._local = self._server.sockets[0].getsockname()[:2]

    def _on_connect(self, protocol: _StreamProtocol) -> None:
        self._connections[protocol.conn_id] = protocol
        self._transports = [p.transport for p in self._connections.values()]
        _log.info(
            "%s: connection %d up (peer %s)",
            self.address,
            protocol.conn_id,
            protocol.transport.get_extra_info("peername"),
        )

    def _on_disconnect(self, protocol: _StreamProtocol, exc: Exception | None) -> None:
        del self._connections[protocol.conn_id]
        self._transports = [p.transport for p in self._connections.values()]
        _log.info("%s: connection %d closed (%s)", self.address, protocol.conn_id, exc or "EOF")
        if self._server is None:
            # A client link does not reconnect; the caller decides what to do.
            self._closed_event.set()

    def send(self, data: bytes) -> None:
        if self._closing:
            raise self._closed_error()
        transports = self._transports
        if not transports:
            self.dropped_no_peer += 1
            return
        written = 0
        for transport in transports:
            if transport.get_write_buffer_size() > WRITE_BUFFER_LIMIT_BYTES:
                self.dropped_backpressure += 1
            else:
                transport.write(data)
                written += 1
        if written:
            self.packets_out += 1
            self.bytes_out += written * len(data)

    @property
    def peer(self) -> object | None:
        if not self._connections:
            return None
        if self._server is None:
            return next(iter(self._connections.values())).transport.get_extra_info("peername")
        return tuple(self._connections)

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._local

    async def _close_resources(self) -> None:
        if self._server is not None:
            self._server.close()
        protocols = list(self._connections.values())
        for protocol in protocols:
            _shut(protocol.transport)
        # Wait for connection_lost so the sockets are really closed on return.
        await asyncio.gather(*(p.lost for p in protocols))
        if self._server is not None:
            await self._server.wait_closed()


# ------------------------------------------------------------------ serial


class _SerialLink(Link):
    """Serial device read via ``loop.add_reader`` and written with ``os.write``."""

    def __init__(self, address: LinkAddress, on_bytes: Receiver | None) -> None:
        super().__init__(address, on_bytes)
        self._loop = asyncio.get_running_loop()
        self._serial: serial.Serial | None = None
        self._fd = -1  # -1: device not open (never opened, closed or lost)
        # Unsent tail of a partially written packet; never more than one packet,
        # so framing survives a full OS buffer and memory stays bounded.
        self._pending = b""

    async def _open(self, loop: asyncio.AbstractEventLoop) -> None:
        self._serial = serial.Serial(self.address.device, self.address.baud, timeout=0)
        self._fd = self._serial.fileno()
        os.set_blocking(self._fd, False)
        loop.add_reader(self._fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, _SERIAL_READ_CHUNK_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lose_device(exc)
            return
        if not data:
            self._lose_device(None)
            return
        self.bytes_in += len(data)
        self._receiver(data, self.address.device)

    def send(self, data: bytes) -> None:
        if self._closing:
            raise self._closed_error()
        fd = self._fd
        if fd < 0:
            self.dropped_no_peer += 1
            return
        if self._pending:
            self.dropped_backpressure += 1
            return
        try:
            n_written = os.write(fd, data)
        except BlockingIOError:
            self.dropped_backpressure += 1
            return
        except OSError as exc:
            self._lose_device(exc)
            self.dropped_no_peer += 1
            return
        if n_written < len(data):
            self._pending = data[n_written:]
            self._loop.add_writer(fd, self._on_writable)
        self.packets_out += 1
        self.bytes_out += len(data)

    def _on_writable(self) -> None:
        try:
            n_written = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lose_device(exc)
            return
        self._pending = self._pending[n_written:]
        if not self._pending:
            self._loop.remove_writer(self._fd)

    def _release(self) -> None:
        if self._fd < 0 or self._serial is None:
            return
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self._serial.close()
        self._fd = -1
        self._pending = b""

    def _lose_device(self, exc: Exception | None) -> None:
        _log.warning("%s: device lost (%s)", self.address, exc or "EOF")
        self._release()
        self._closed_event.set()

    @property
    def peer(self) -> str | None:
        return self.address.device if self._fd >= 0 else None

    async def _close_resources(self) -> None:
        self._release()


# ----------------------------------------------------------------- factory

_LINK_TYPES: dict[str, type[_UdpLink | _TcpLink | _SerialLink]] = {
    "udpin": _UdpLink,
    "udpout": _UdpLink,
    "tcp": _TcpLink,
    "tcpin": _TcpLink,
    "serial": _SerialLink,
}


async def open_link(address: LinkAddress | str, *, on_bytes: Receiver | None = None) -> Link:
    """Open a link on a connection URL (see :mod:`mavio.url`).

    Parameters
    ----------
    address : LinkAddress or str
        Parsed address or URL text.
    on_bytes : callable, optional
        ``on_bytes(data, source)`` called synchronously for every chunk of
        received bytes; replace later with :meth:`Link.set_receiver`.

    Returns
    -------
    Link
        Open link; close it with ``await link.close()`` or ``async with``.

    Raises
    ------
    LinkConfigError
        If the URL text is invalid.
    OSError
        If the socket or device cannot be opened (e.g. connection refused).
    """
    if isinstance(address, str):
        address = parse_url(address)
    loop = asyncio.get_running_loop()
    link = _LINK_TYPES[address.scheme](address, on_bytes)
    await link._open(loop)
    _log.info("opened %s (local %s)", address, link.local_address)
    return link
