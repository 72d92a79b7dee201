"""DDS I/O layer shared by ``companion`` and ``sitl_stub``: the twin of :mod:`mavio` for PX4 >= 1.15.

PX4 1.15+ takes per-motor commands from a companion only over uXRCE-DDS (PX4's client on the
flight controller, Micro XRCE-DDS Agent on the companion, plain DDS between the agent and us).
This package speaks that plain DDS with cyclonedds-python, without ROS 2:

- :mod:`ddsio.px4_msgs`  the PX4 messages as DDS types, per release, and the registry
  :func:`~ddsio.px4_msgs.message_types`
- :mod:`ddsio.topics`    PX4's topic-name rule and choosing among discovered names
- :mod:`ddsio.qos`       the QoS of both sides of the bridge
- :mod:`ddsio.config`    domain ids and a loopback-only Cyclone configuration
- :mod:`ddsio.participant`  :class:`DdsLink`, the asyncio participant
- :mod:`ddsio.record`    record files of the samples sent and received
- :mod:`ddsio.bench`     the receive-latency benchmark

cyclonedds is the optional extra ``dds``: without it, importing this package fails with a one-line
message that names the install command (docs/px4_dds.md section 1). Nothing outside ``ddsio`` and
the stub's PX4 DDS personality imports it at module level, so the base install never needs it
(tests/test_layers.py).
"""

from ddsio import _cyclone  # first: the one-line error when cyclonedds is missing
from ddsio.config import loopback_config
from ddsio.errors import (
    DdsConfigError,
    DdsLinkClosedError,
    DdsPeerLostError,
    DdsTimeoutError,
    RecordFormatError,
    RecordPathError,
    TopicNotFoundError,
    TopicVersionMismatchError,
)
from ddsio.participant import DdsLink, DdsReader, DdsWriter, RemoteEndpoint
from ddsio.px4_msgs import RELEASES, message_types
from ddsio.record import DdsRecord, DdsRecorder, decode_record, read_records
from ddsio.topics import TopicMatch, topic_name

__all__ = [
    "RELEASES",
    "DdsConfigError",
    "DdsLink",
    "DdsLinkClosedError",
    "DdsPeerLostError",
    "DdsReader",
    "DdsRecord",
    "DdsRecorder",
    "DdsTimeoutError",
    "DdsWriter",
    "RecordFormatError",
    "RecordPathError",
    "RemoteEndpoint",
    "TopicMatch",
    "TopicNotFoundError",
    "TopicVersionMismatchError",
    "decode_record",
    "loopback_config",
    "message_types",
    "read_records",
    "topic_name",
]

del _cyclone
