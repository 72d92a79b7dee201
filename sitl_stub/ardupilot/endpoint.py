"""Asyncio side of the ArduPilot personality: one link, the vehicle, a clock with a speed-up factor.

The vehicle runs in batches of :data:`BATCH_STEPS` 400 Hz steps (10 ms of simulated time, the
bridge script's period) every ``10 ms / speedup`` of wall time; what the batch produced is
sent at its end. Received packets are decoded and handed to the vehicle at once (the script
sees them at its next call, as on ArduPilot). A batch that starts more than one batch period
late re-anchors the clock (counted in :attr:`ArduPilotEndpoint.overruns`): simulated time
then falls behind wall time instead of bursting. HEARTBEAT at 1 Hz of simulated time.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterable

from mavio.codec import MavlinkCodec
from mavio.transport import Link, open_link
from mavio.url import LISTEN_SCHEMES, LinkAddress

from .vehicle import LOOP_RATE_HZ, ArduPilotVehicle, Message

__all__ = ["BATCH_STEPS", "ArduPilotEndpoint"]

_log = logging.getLogger(__name__)

BATCH_STEPS = 4
_HEARTBEAT_STEPS = int(LOOP_RATE_HZ)


class ArduPilotEndpoint:
    """An :class:`ArduPilotVehicle` served on one MAVLink link; create it with :meth:`open`."""

    def __init__(self, vehicle: ArduPilotVehicle, link: Link, codec: MavlinkCodec, speedup: float) -> None:
        self.vehicle = vehicle
        self.link = link
        self.codec = codec
        self.speedup = speedup
        self.overruns = 0
        self.handler_errors = 0
        self._stop = asyncio.Event()

    @classmethod
    async def open(cls, vehicle: ArduPilotVehicle, url: str, speedup: float = 1.0) -> ArduPilotEndpoint:
        """Open ``url`` (see :mod:`mavio.url`); raises LinkConfigError or OSError."""
        codec = MavlinkCodec(vehicle.config.system_id, 1, dialect="ardupilotmega")
        link = await open_link(url)
        endpoint = cls(vehicle, link, codec, speedup)
        link.set_receiver(endpoint._on_bytes)
        return endpoint

    @property
    def local_url(self) -> str:
        address, local = self.link.address, self.link.local_address
        if address.scheme in LISTEN_SCHEMES and local is not None:
            return str(LinkAddress(scheme=address.scheme, host=local[0], port=local[1]))
        return str(address)

    @property
    def listening(self) -> bool:
        return self.link.address.scheme in LISTEN_SCHEMES

    def stop(self) -> None:
        self._stop.set()

    async def run(self, duration_s: float | None) -> None:
        """Fly until :meth:`stop`, the link closes, or ``duration_s`` of simulated time."""
        async with asyncio.TaskGroup() as tg:
            clock = tg.create_task(self._clock(duration_s), name="clock")
            watch = tg.create_task(self._watch_link(), name="link-watch")
            await self._stop.wait()
            clock.cancel()
            watch.cancel()

    async def close(self) -> None:
        await self.link.close()

    def _send(self, msgs: Iterable[Message]) -> None:
        for msg in msgs:
            self.link.send(self.codec.encode(msg))

    def _on_bytes(self, data: bytes, source: object) -> None:
        for msg in self.codec.parse(data, source, datagram=self.link.datagrams):
            try:
                replies = self.vehicle.receive(msg)
            except Exception:  # one bad message must never stop the simulation
                self.handler_errors += 1
                _log.exception("handling %s failed", msg.get_type())
                continue
            self._send(replies)

    async def _watch_link(self) -> None:
        await self.link.wait_closed()
        _log.warning("link %s closed: stopping", self.link.address)
        self._stop.set()

    async def _clock(self, duration_s: float | None) -> None:
        vehicle = self.vehicle
        batch_wall_s = BATCH_STEPS / LOOP_RATE_HZ / self.speedup
        deadline = time.monotonic()
        while duration_s is None or vehicle.time_s < duration_s:
            out: list[Message] = []
            for _ in range(BATCH_STEPS):
                if vehicle.step_index % _HEARTBEAT_STEPS == 0:
                    out.append(vehicle.heartbeat())
                out.extend(vehicle.step())
            self._send(out)
            deadline += batch_wall_s
            now = time.monotonic()
            if now < deadline:
                await asyncio.sleep(deadline - now)
            else:
                if now - deadline > batch_wall_s:
                    self.overruns += 1
                    deadline = now
                await asyncio.sleep(0)
        self._stop.set()
