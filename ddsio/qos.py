"""QoS of the endpoints on both sides of PX4's bridge, and their Cyclone form.

What PX4's uXRCE-DDS client asks of the agent (``src/modules/uxrce_dds_client/utilities.hpp``
@69e96d9; ``docs/en/middleware/uxrce_dds.md`` @f64e857), carried through to Fast DDS:

* PX4 publishers (``fmu/out/*``): BEST_EFFORT, TRANSIENT_LOCAL, KEEP_LAST;
* PX4 subscribers (``fmu/in/*``): BEST_EFFORT, VOLATILE, KEEP_LAST (2 x the uORB queue).

So a companion reader must be BEST_EFFORT: a RELIABLE reader does not match a BEST_EFFORT writer,
and nothing says so (tests/ddsio/test_participant.py shows it). Commands at 100-400 Hz go out
BEST_EFFORT, VOLATILE, KEEP_LAST(1): a late motor command is worth nothing.

Writers are held to XCDR1 (``use_cdrv0_representation``): the agent strips the 4-byte header
without looking at it, so an XCDR2 sample would reach PX4 mis-parsed.
"""

from __future__ import annotations

from dataclasses import dataclass

from cyclonedds.core import Policy, Qos

from ddsio.errors import DdsConfigError

__all__ = ["COMPANION_READER", "COMPANION_WRITER", "PX4_READER", "PX4_WRITER", "EndpointQos"]


@dataclass(frozen=True, slots=True)
class EndpointQos:
    """Reliability, durability and history depth of one reader or writer.

    Attributes
    ----------
    reliable : bool
        RELIABLE when true, BEST_EFFORT otherwise.
    transient_local : bool
        TRANSIENT_LOCAL when true (late joiners get the last samples), VOLATILE otherwise.
    depth : int
        KEEP_LAST depth (samples), at least 1.
    """

    reliable: bool
    transient_local: bool
    depth: int

    def __post_init__(self) -> None:
        if not (isinstance(self.depth, int) and self.depth >= 1):
            raise DdsConfigError(f"QoS depth {self.depth!r}: use an integer >= 1")

    def writer_qos(self) -> Qos:
        """Cyclone QoS for a writer: these policies and XCDR1 only."""
        return Qos(*self._policies(), Policy.DataRepresentation(use_cdrv0_representation=True))

    def reader_qos(self) -> Qos:
        """Cyclone QoS for a reader: these policies; XCDR1 and XCDR2 samples both accepted."""
        return Qos(*self._policies(),
                   Policy.DataRepresentation(use_cdrv0_representation=True, use_xcdrv2_representation=True))

    def _policies(self) -> tuple[object, ...]:
        reliability = (Policy.Reliability.Reliable(max_blocking_time=0) if self.reliable
                       else Policy.Reliability.BestEffort)
        durability = Policy.Durability.TransientLocal if self.transient_local else Policy.Durability.Volatile
        return reliability, durability, Policy.History.KeepLast(self.depth)


#: The companion's command writers (motors, heartbeat, commands).
COMPANION_WRITER = EndpointQos(reliable=False, transient_local=False, depth=1)
#: The companion's telemetry readers; a few samples of slack for a busy event loop.
COMPANION_READER = EndpointQos(reliable=False, transient_local=False, depth=4)
#: What PX4's agent offers on fmu/out (the SITL stub's PX4 peer copies it).
PX4_WRITER = EndpointQos(reliable=False, transient_local=True, depth=1)
#: What PX4's agent asks for on fmu/in (2 x an 8-deep uORB queue).
PX4_READER = EndpointQos(reliable=False, transient_local=False, depth=16)
