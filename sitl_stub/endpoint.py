"""Asyncio side of the SITL stub: one link, one codec, the vehicle, and the clocks.

Received bytes are parsed and answered synchronously inside the link's receive
callback (no task switch, no queue). Tasks: ``heartbeat`` (HEARTBEAT + SYS_STATUS at
1 Hz wall clock in both modes) and either

- ``clock`` (real time): one :meth:`~sitl_stub.vehicle.Vehicle.step` per control
  period on ``time.monotonic()`` deadlines. A step that starts more than one period
  late counts in :attr:`StubEndpoint.overruns` and re-anchors the deadlines: the
  missed periods are not simulated, so simulated time falls behind wall time by
  that much instead of bursting to catch up; or
- ``lockstep-resend`` (lockstep): the vehicle steps once per actuator command inside
  the receive callback and the new sample leaves at once (the step's ACTUATOR_OUTPUT_STATUS,
  when due, right after it). The first sample goes out
  on the first peer heartbeat; while no command arrives, the current sample (same
  ``time_boot_ms``) is sent again every :data:`LOCKSTEP_RESEND_S` of wall time.

In lockstep over UDP the stub has nothing to do between its sample and the peer's
command, so after every sample its link spins until the command is waiting in the socket
(:data:`mavio.transport.LOCKSTEP_POLL`, at most 1 ms) instead of sleeping in the event
loop until it arrives.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterable
from types import TracebackType

from mavio.codec import MavlinkCodec
from mavio.signing import SigningGuard
from mavio.transport import LOCKSTEP_POLL, Link, open_link
from mavio.url import LISTEN_SCHEMES, LinkAddress
from sitl_stub.vehicle import Message, Vehicle

__all__ = ["HEARTBEAT_PERIOD_S", "LOCKSTEP_RESEND_S", "StubEndpoint"]

_log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 1.0
LOCKSTEP_RESEND_S = 0.5
#: udpin: the peer's address may change only after it was silent this long (s).
PEER_SILENCE_S = 3.0
_HEARTBEAT_ID = 0


class StubEndpoint:
    """A :class:`Vehicle` served on one MAVLink link; create it with :meth:`open`.

    Attributes
    ----------
    vehicle : Vehicle
    link : Link
    codec : MavlinkCodec
        Encodes as the vehicle's system/component; ``codec.bad_packets`` counts
        malformed input.
    overruns : int
        Real-time steps that started more than one control period late.
    resends : int
        Lockstep samples sent again because no command arrived.
    handler_errors : int
        Messages whose handling raised (logged; the simulation goes on).
    """

    def __init__(self, vehicle: Vehicle, link: Link, codec: MavlinkCodec) -> None:
        self.vehicle = vehicle
        self.link = link
        self.codec = codec
        self.overruns = 0
        self.resends = 0
        self.handler_errors = 0
        self._lockstep = vehicle.config.lockstep
        self._stop = asyncio.Event()
        self._duration_s: float | None = None
        self._last_sample_wall_s = time.monotonic()
        self._peer_heard_s = 0.0

    @classmethod
    async def open(cls, vehicle: Vehicle, url: str | LinkAddress, *,
                   signing: SigningGuard | None = None) -> StubEndpoint:
        """Open the link on ``url`` (see :mod:`mavio.url`) and attach the vehicle to it;
        with ``signing``, packets are signed and unsigned or badly signed ones refused.

        Raises
        ------
        mavio.LinkConfigError
            Invalid URL.
        OSError
            The socket or device cannot be opened.
        """
        codec = MavlinkCodec(vehicle.config.system_id, vehicle.config.component_id, signing=signing)
        link = await open_link(url)
        if vehicle.config.lockstep and link.datagrams:
            link.answer_poll = LOCKSTEP_POLL
        endpoint = cls(vehicle, link, codec)
        link.set_receiver(endpoint._on_bytes)
        return endpoint

    @property
    def listening(self) -> bool:
        """Whether peers connect to us (udpin, tcpin) rather than we to them."""
        return self.link.address.scheme in LISTEN_SCHEMES

    @property
    def local_url(self) -> str:
        """Where peers reach us: the bound address for udpin/tcpin, else the configured URL."""
        address = self.link.address
        local = self.link.local_address
        if self.listening and local is not None:
            return str(LinkAddress(scheme=address.scheme, host=local[0], port=local[1]))
        return str(address)

    def stop(self) -> None:
        """Make :meth:`run` return (safe from a signal handler)."""
        self._stop.set()

    async def run(self, duration_s: float | None = None) -> None:
        """Serve until :meth:`stop`, the link closes, or ``duration_s`` elapses.

        Parameters
        ----------
        duration_s : float, optional
            Simulated seconds in lockstep, wall seconds in real time; ``None``: no limit.
        """
        self._duration_s = duration_s
        self._last_sample_wall_s = time.monotonic()
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(self._heartbeats(), name="heartbeat"),
                tg.create_task(self._watch_link(), name="link-watch"),
            ]
            if self._lockstep:
                tasks.append(tg.create_task(self._lockstep_resend(), name="lockstep-resend"))
            else:
                tasks.append(tg.create_task(self._real_time_clock(), name="clock"))
                if duration_s is not None:
                    tasks.append(tg.create_task(self._stop_after(duration_s), name="duration"))
            await self._stop.wait()
            for task in tasks:
                task.cancel()
        counters = self.vehicle.counters
        _log.info(
            "stopped at t = %.3f s: %d steps, %d commands, %d overruns, %d bad packets, %s",
            self.vehicle.time_s, counters.steps, counters.actuator_commands, self.overruns,
            self.codec.bad_packets, counters,
        )

    async def close(self) -> None:
        """Close the link."""
        await self.link.close()

    async def __aenter__(self) -> StubEndpoint:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    # ------------------------------------------------------------ internals

    def _send(self, msgs: Iterable[Message]) -> None:
        link, codec = self.link, self.codec
        for msg in msgs:
            link.send(codec.encode(msg))

    def _follow_peer(self, msg: Message, source: object) -> None:
        """udpin: send to the first peer that sent a HEARTBEAT, not to whoever sent last; move
        to another heartbeat's address only after the peer was silent :data:`PEER_SILENCE_S`."""
        now = time.monotonic()
        link = self.link
        if link.locked and source == link.peer:
            self._peer_heard_s = now
        elif msg.get_msgId() == _HEARTBEAT_ID and (not link.locked or now - self._peer_heard_s > PEER_SILENCE_S):
            if link.locked:
                _log.warning("peer %s silent %.1f s: now sending to %s", link.peer, now - self._peer_heard_s, source)
            link.lock_peer(source)
            self._peer_heard_s = now

    def _on_bytes(self, data: bytes, source: object) -> None:
        vehicle = self.vehicle
        follow = self.link.address.scheme == "udpin"
        for msg in self.codec.parse(data, source, datagram=self.link.datagrams):
            if follow:
                self._follow_peer(msg, source)
            samples = vehicle.counters.samples
            try:
                replies = vehicle.receive(msg)
            except Exception:  # one bad message must never stop the simulation
                self.handler_errors += 1
                _log.exception("handling %s from %s failed", msg.get_type(), source)
                continue
            if replies:
                self._send(replies)
                self._send(vehicle.deferred_messages())  # after the sample the peer waits for
            if vehicle.counters.samples != samples:
                self._last_sample_wall_s = time.monotonic()
        if self._lockstep and self._duration_s is not None and vehicle.time_s >= self._duration_s:
            self._stop.set()

    async def _heartbeats(self) -> None:
        while True:
            self._send(self.vehicle.heartbeat_messages())
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    async def _watch_link(self) -> None:
        await self.link.wait_closed()
        _log.warning("link %s closed: stopping", self.link.address)
        self._stop.set()

    async def _stop_after(self, duration_s: float) -> None:
        await asyncio.sleep(duration_s)
        self._stop.set()

    async def _real_time_clock(self) -> None:
        period_s = self.vehicle.period_s
        deadline = time.monotonic()
        while True:
            deadline += period_s
            now = time.monotonic()
            if now < deadline:
                await asyncio.sleep(deadline - now)
            elif now - deadline > period_s:
                self.overruns += 1
                _log.debug("overrun: step %.1f ms late", (now - deadline) * 1e3)
                deadline = now
            self._send(self.vehicle.step())
            self._send(self.vehicle.deferred_messages())

    async def _lockstep_resend(self) -> None:
        vehicle = self.vehicle
        while True:
            wait_s = self._last_sample_wall_s + LOCKSTEP_RESEND_S - time.monotonic()
            if wait_s > 0.0:
                await asyncio.sleep(wait_s)
                continue
            if vehicle.peer_seen and vehicle.telemetry_enabled:
                self._send(vehicle.sample_messages())
                self.resends += 1
            self._last_sample_wall_s = time.monotonic()
