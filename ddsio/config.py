"""Cyclone DDS configuration: domain ids, and a loopback-only configuration for tests and local runs.

Without an explicit configuration Cyclone reads ``CYCLONEDDS_URI`` (a file URI or inline XML), as
every Cyclone program does; :class:`~ddsio.participant.DdsLink` passes ``config=None`` through to
that. :func:`loopback_config` is the one call that keeps a process on the loopback interface: no
multicast, unicast discovery of the peer 127.0.0.1 (participant indices picked automatically, so
several processes share the host). The same XML reached 400 Hz over loopback between two
cyclonedds-python processes (docs/px4_dds.md section 4).
"""

from __future__ import annotations

from ddsio.errors import DdsConfigError

__all__ = ["MAX_DOMAIN_ID", "loopback_config", "validate_domain_id"]

#: Highest DDS domain id with valid RTPS port numbers (7400 + 250 * id must stay below 65536).
MAX_DOMAIN_ID = 232

# MaxAutoParticipantIndex bounds how many participants share the host (default 9; the tests run a
# few processes at once, other engineers' tests may too).
_LOOPBACK_XML = (
    '<CycloneDDS><Domain id="any">'
    '<General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    '<AllowMulticast>false</AllowMulticast></General>'
    '<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>31</MaxAutoParticipantIndex>'
    '<Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    '</Domain></CycloneDDS>'
)


def loopback_config() -> str:
    """Cyclone XML that keeps DDS traffic on ``lo``: no multicast, unicast peer 127.0.0.1.

    Pass it as ``DdsLink(config=...)`` or put it in ``CYCLONEDDS_URI`` for a child process.
    """
    return _LOOPBACK_XML


def validate_domain_id(domain_id: int) -> int:
    """``domain_id`` if it is an integer in 0..:data:`MAX_DOMAIN_ID` (PX4's ``UXRCE_DDS_DOM_ID``).

    Raises
    ------
    DdsConfigError
        Naming the value.
    """
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise DdsConfigError(f"domain_id {domain_id!r}: use an integer in 0..{MAX_DOMAIN_ID}")
    return domain_id
