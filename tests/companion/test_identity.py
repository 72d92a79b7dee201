"""companion.identity: the relock rule and who may command, as pure functions of time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import AutopilotSelector, ServiceConfig
from companion.identity import RELOCK_SILENCE_S, RELOCK_STREAM_S, Identity, check_can_fly
from mixers.errors import ConfigError

OLD, NEW = ("127.0.0.1", 1000), ("127.0.0.1", 2000)


def message(kind: str, system: int = 1, component: int = 1):
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    msg = (mav.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4) if kind == "heartbeat"
           else mav.attitude_encode(0, 0, 0, 0, 0.0, 0.0, 0.0))
    msg.pack(mav)
    return msg


def locked(config: ServiceConfig | None = None) -> Identity:
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    identity = Identity(config or ServiceConfig(), encoder, signed=False, track_address=True)
    assert identity.lock(message("heartbeat"), OLD, 0.0)
    return identity


def stream(identity: Identity, start_s: float, end_s: float, period_s: float = 0.1) -> list[str]:
    """The autopilot's ids from NEW every period (heartbeat each second); announcements made."""
    said, t, k = [], start_s, 0
    while t <= end_s + 1e-9:
        text = identity.consider_relock(message("heartbeat" if k % 10 == 0 else "attitude"), NEW, t)
        if text is not None:
            said.append(text)
        t, k = t + period_s, k + 1
    return said


def test_relock_needs_the_old_address_silent_and_a_continuous_stream_from_the_new() -> None:
    identity = locked()
    assert identity.from_autopilot_address(OLD, 1.0)  # last heard at 1 s
    assert stream(identity, 1.0, 1.0 + RELOCK_SILENCE_S - 0.05) == [], "old address not silent long enough"
    said = stream(identity, 1.0 + RELOCK_SILENCE_S, 1.0 + RELOCK_SILENCE_S + RELOCK_STREAM_S)
    assert len(said) == 1 and "re-locked" in said[0] and identity.address == NEW and identity.relocks == 1


def test_a_stream_with_gaps_never_relocks() -> None:
    identity = locked()
    said = []
    for burst in range(10):  # 0.3 s bursts with 0.6 s gaps, long after the old address fell silent
        said += stream(identity, 10.0 + burst * 0.9, 10.3 + burst * 0.9)
    assert said == [] and identity.address == OLD


def test_another_system_id_never_relocks() -> None:
    identity = locked()
    t = 10.0
    while t < 20.0:
        assert identity.consider_relock(message("heartbeat", system=2), NEW, t) is None
        t += 0.1
    assert identity.address == OLD


def test_null_autopilot_system_id_needs_required_signing() -> None:
    with pytest.raises(ConfigError, match=r"autopilot\.system_id: required unless signing"):
        check_can_fly(ServiceConfig(autopilot=AutopilotSelector(system_id=None)))
    check_can_fly(ServiceConfig())  # default 1


def test_our_system_id_follows_the_autopilot_unless_configured() -> None:
    assert locked().own_ids == (1, 191)
    encoder = mavlink.MAVLink(None, srcSystem=9, srcComponent=191)
    identity = Identity(ServiceConfig(system_id=9, autopilot=AutopilotSelector(system_id=None)), encoder,
                        signed=True, track_address=False)
    identity.lock(message("heartbeat", system=4), None, 0.0)
    assert identity.autopilot == (4, 1) and identity.own_ids == (9, 191)
