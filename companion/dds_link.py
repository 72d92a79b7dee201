"""The px4-dds output's link to PX4: a plain DDS participant (cyclonedds, no ROS 2), and nothing more.

The service runs :meth:`Px4DdsLink.run` as one task of its TaskGroup (the output's registry entry
names it, :data:`companion.outputs.OUTPUTS`):

1. a :class:`ddsio.DdsLink` on ``px4_dds.domain_id`` with its namespace and release; Cyclone takes its
   configuration from ``CYCLONEDDS_URI``, as every Cyclone program does (a DDS domain is open to anyone
   on the network: docs/px4_dds.md section 10 has the deployment rule);
2. it discovers, within :data:`DISCOVERY_TIMEOUT_S`, the names PX4 gives its topics on the wire (the
   ``_vN`` suffixes differ per release): the rates topic, ``vehicle_odometry`` (attitude),
   ``vehicle_status`` and ``vehicle_command_ack`` to read; ``actuator_motors``,
   ``offboard_control_mode``, ``vehicle_thrust_setpoint`` and ``vehicle_command`` to write; and reads
   the companion's own setpoint topic (:func:`companion.outputs.px4_dds.setpoint_topic`);
3. every sample goes to :meth:`companion.service.Service.on_output_input` inside the event loop, which
   writes the answer through :meth:`send` at once (no task switch on the way);
4. it watches ``vehicle_status``: PX4 gone (every writer unmatched) is said, and with ``reconnect:
   false`` ends the service (exit 1); otherwise DDS finds PX4 again by itself.

With ``px4_dds.record`` every sample in and out goes to a DDS record file (:mod:`ddsio.record`),
which ``companion replay`` reads. The participant is deleted when the task ends, whatever ends it:
from then on nothing is sent, so PX4's offboard-loss failsafe takes over after ``COM_OF_LOSS_T``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import time
from typing import TYPE_CHECKING, Any

from ddsio import DdsLink, DdsRecorder
from ddsio.errors import (
    DdsConfigError,
    DdsLinkClosedError,
    DdsPeerLostError,
    DdsTimeoutError,
    RecordFormatError,
    RecordPathError,
)

from .outputs.px4_dds import Px4Dds, setpoint_topic

if TYPE_CHECKING:
    from ddsio import DdsWriter

    from .service import Service

log = logging.getLogger(__name__)

#: Longest wait for PX4's topics to show up (s); then the service stops with exit code 1.
DISCOVERY_TIMEOUT_S = 30.0
#: vehicle_status is looked at this often (s) for PX4's disappearance.
WATCH_PERIOD_S = 1.0
_READ = ("vehicle_odometry", "vehicle_status", "vehicle_command_ack")
_WRITE = ("actuator_motors", "offboard_control_mode", "vehicle_thrust_setpoint", "vehicle_command")


class Px4DdsLink:
    """The link (module docstring) of ``service``, whose output is :class:`Px4Dds`.

    Attributes
    ----------
    topics : dict
        Base topic -> the DDS name in use, once discovered.
    dropped : int
        Samples not written because PX4's reader of the topic had gone.
    """

    def __init__(self, service: Service) -> None:
        output = service.loop.output
        if not isinstance(output, Px4Dds):
            raise TypeError(f"the DDS link serves output px4-dds, not {output.name}")
        self._service = service
        self._px4 = output.px4
        self._writers: dict[type, DdsWriter[Any]] = {}
        self.topics: dict[str, str] = {}
        self.dropped = 0

    def send(self, message: Any) -> None:
        """Write one of the output's samples on its topic (best effort, never blocks)."""
        try:
            self._writers[type(message)].write(message)
        except DdsPeerLostError:
            self.dropped += 1  # PX4's reader went away; the watch says so

    async def run(self) -> None:
        """Serve until cancelled; a failure to start or a loss without reconnect stops the service."""
        px4 = self._px4
        try:
            recorder = DdsRecorder(px4.record) if px4.record is not None else None
        except (RecordPathError, RecordFormatError) as exc:
            self._service.output_link_failed(f"px4_dds.record: {exc}")
            return
        try:
            async with DdsLink(domain_id=px4.domain_id, namespace=px4.namespace, release=px4.release,
                               recorder=recorder) as link:
                await self._serve(link)
        except (DdsTimeoutError, DdsConfigError, DdsLinkClosedError, ValueError) as exc:
            self._service.output_link_failed(f"px4-dds: {exc}")
        finally:
            if recorder is not None:
                recorder.close()

    async def _serve(self, link: DdsLink) -> None:
        px4 = self._px4
        if "CYCLONEDDS_URI" not in os.environ:
            log.warning("px4-dds: DDS domain %d with Cyclone's defaults (every interface, multicast): anyone on "
                        "the network can command the motors; see docs/px4_dds.md section 10", px4.domain_id)
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        on_input = self._service.on_output_input
        for base in _WRITE:  # first: a sample read is answered at once
            writer = await link.open_writer(base, timeout_s=max(0.0, deadline - time.monotonic()))
            self._writers[writer.message_type] = writer
        readers = {}
        for base in dict.fromkeys((px4.rates_topic, *_READ)):
            readers[base] = await link.open_reader(base, timeout_s=max(0.0, deadline - time.monotonic()),
                                                   on_sample=on_input)
        setpoints = link.reader("vehicle_attitude_setpoint", topic=setpoint_topic(px4.namespace), on_sample=on_input)
        self.topics = {**{base: r.topic for base, r in readers.items()},
                       **{w.base: w.topic for w in self._writers.values()}, "setpoints": setpoints.topic}
        print(f"companion: px4-dds ready {json.dumps({'release': px4.release, 'topics': self.topics})}", flush=True)
        log.info("px4-dds: PX4 %s on domain %d, rates from %s", px4.release, px4.domain_id,
                 self.topics[px4.rates_topic])
        await self._watch(readers["vehicle_status"])

    async def _watch(self, status: Any) -> None:
        lost = False
        while True:
            try:
                await status.receive(timeout_s=WATCH_PERIOD_S)
            except DdsTimeoutError:
                continue  # a quiet status is the loop's business (its samples go stale)
            except DdsPeerLostError:
                if not self._service.config.reconnect:
                    self._service.output_link_failed("px4-dds: PX4 left the DDS domain and reconnect is off")
                    return
                if not lost:
                    lost = True
                    log.warning("px4-dds: PX4 left the DDS domain; waiting for it to come back")
                await asyncio.sleep(WATCH_PERIOD_S)
                continue
            if lost:
                lost = False
                log.warning("px4-dds: PX4 is back on the DDS domain")
