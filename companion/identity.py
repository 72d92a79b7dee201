"""Who the autopilot is, who we speak as, and who may command us: one owner.

:class:`Identity` is the only place that decides

* which HEARTBEAT locks the service onto an autopilot (ids from the config; without
  MAVLink 2 signing a configured ``autopilot.system_id`` is required: see
  :func:`check_can_fly`);
* the system id of our own packets (``system_id``, or the autopilot's once locked);
  it sets the encoder's ``srcSystem`` and nothing else does;
* on ``udpin``, the address the autopilot is heard at, and when that may change.
  **Relock rule**: the old address silent for :data:`RELOCK_SILENCE_S` *and* the
  autopilot's ids heard from one new address continuously (no gap above
  :data:`RELOCK_MAX_GAP_S`) for :data:`RELOCK_STREAM_S`, including a HEARTBEAT;
  each relock is announced (STATUSTEXT and log);
* which senders' operator commands count: a configured ``operators`` entry, or
  with signing on any sender (a signed packet already proves it holds the key).

It is pure: no sockets, no clocks; times are passed in (seconds, monotonic).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.errors import ConfigError

from .config import ServiceConfig

#: The old address must have been silent this long before a relock (s).
RELOCK_SILENCE_S = 3.0
#: ... and the new one must have streamed the autopilot's ids this long (s) ...
RELOCK_STREAM_S = 2.0
#: ... without a gap longer than this (s).
RELOCK_MAX_GAP_S = 0.5
_MAX_CANDIDATES = 8

#: Autopilot types that are not vehicles (ground stations, companions, gimbals...).
_NOT_VEHICLES = {
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_ADSB,
    mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_ANTENNA_TRACKER,
}


def check_can_fly(config: ServiceConfig) -> None:
    """Refuse a configuration that would let the first plausible heartbeat take the vehicle.

    Raises
    ------
    ConfigError
        Neither ``signing`` (with ``require: true``) nor ``autopilot.system_id`` is configured.
    """
    if not requires_signature(config) and config.autopilot.system_id is None:
        raise ConfigError("autopilot.system_id: required unless signing is required (null would lock onto "
                          "the first heartbeat from anyone); set it, or configure signing: {key_file: PATH}")


def requires_signature(config: ServiceConfig) -> bool:
    """Whether every packet the service accepts carries our key's signature."""
    return config.signing is not None and config.signing.require


@dataclass(slots=True)
class _Candidate:
    first_s: float
    last_s: float
    heartbeat: bool = False


class Identity:
    """The autopilot's ids and address, our own ids, and the operators allowed to command.

    Parameters
    ----------
    config : ServiceConfig
    encoder : pymavlink MAVLink
        The encoder whose ``srcSystem`` is our system id.
    signed : bool
        Whether every accepted packet was signed with our key (:func:`requires_signature`).
    track_address : bool
        True on links where one socket hears many senders (udpin).
    """

    def __init__(self, config: ServiceConfig, encoder: mavlink.MAVLink, *, signed: bool,
                 track_address: bool) -> None:
        self._wanted = config.autopilot
        self._own_system_fixed = config.system_id is not None
        self._encoder = encoder
        self.signed = signed
        self.track_address = track_address
        self.operators = frozenset(config.operators)
        self.autopilot: tuple[int, int] | None = None
        self.address: object | None = None
        self.last_heard_s = 0.0
        self.relocks = 0
        self._candidates: dict[object, _Candidate] = {}

    @property
    def own_ids(self) -> tuple[int, int]:
        return self._encoder.srcSystem, self._encoder.srcComponent

    # --- locking ---------------------------------------------------------------------------

    def is_autopilot_heartbeat(self, msg: mavlink.MAVLink_message) -> bool:
        """A HEARTBEAT from a vehicle autopilot with the configured ids."""
        if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return False
        wanted = self._wanted
        if wanted.system_id is not None and msg.get_srcSystem() != wanted.system_id:
            return False
        return (msg.get_srcComponent() == wanted.component_id and msg.type not in _NOT_VEHICLES
                and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)

    def lock(self, msg: mavlink.MAVLink_message, source: object, arrival_s: float) -> bool:
        """Lock onto the sender of ``msg`` if it is our autopilot's heartbeat; True if locked now."""
        if self.autopilot is not None or not self.is_autopilot_heartbeat(msg):
            return False
        self.autopilot = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._own_system_fixed:
            self._encoder.srcSystem = self.autopilot[0]  # speak as part of the vehicle we serve
        if self.track_address:
            self.address = source
        self.last_heard_s = arrival_s
        return True

    # --- addresses (udpin) -----------------------------------------------------------------

    def from_autopilot_address(self, source: object, arrival_s: float) -> bool:
        """Whether bytes from ``source`` may be the autopilot's (before a lock: anyone's)."""
        if self.address is None or source == self.address:
            if self.address is not None:
                self.last_heard_s = arrival_s
            return True
        return False

    def consider_relock(self, msg: mavlink.MAVLink_message, source: object, arrival_s: float) -> str | None:
        """Feed a message from a non-locked address; returns the announcement when the lock moves."""
        if self.autopilot is None or (msg.get_srcSystem(), msg.get_srcComponent()) != self.autopilot:
            return None
        candidate = self._candidates.get(source)
        if candidate is None or arrival_s - candidate.last_s > RELOCK_MAX_GAP_S:
            if candidate is None and len(self._candidates) >= _MAX_CANDIDATES:
                del self._candidates[next(iter(self._candidates))]
            candidate = self._candidates[source] = _Candidate(first_s=arrival_s, last_s=arrival_s)
        candidate.last_s = arrival_s
        candidate.heartbeat |= self.is_autopilot_heartbeat(msg)
        silent_s = arrival_s - self.last_heard_s
        if (silent_s < RELOCK_SILENCE_S or not candidate.heartbeat
                or arrival_s - candidate.first_s < RELOCK_STREAM_S):
            return None
        old = self.address
        self.address = source
        self.last_heard_s = arrival_s
        self.relocks += 1
        self._candidates.clear()
        return (f"companion: autopilot {self.autopilot[0]}/{self.autopilot[1]} silent {silent_s:.1f} s at {old}, "
                f"streaming {arrival_s - candidate.first_s:.1f} s from {source}: re-locked")

    # --- operators -------------------------------------------------------------------------

    def may_command(self, msg: mavlink.MAVLink_message) -> bool:
        """Operator commands only from configured senders, or any signed sender."""
        return self.signed or (msg.get_srcSystem(), msg.get_srcComponent()) in self.operators
