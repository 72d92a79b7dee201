"""Which message layout and version each supported PX4 release uses, per topic.

:func:`message_types` is the registry: ``{base_topic: (type, message_version)}`` for a release.
``message_version`` is the ``MESSAGE_VERSION`` constant of the release's .msg (0 where the .msg has
none, as in 1.15, which PX4's topic-name rule treats alike: no ``_vN`` suffix). The layout is chosen
by the configured release; the topic names actually on the wire are discovered at run time
(:mod:`ddsio.topics`), which also catches a peer whose version differs from the release's.

Per release (docs/px4_dds.md section 2 has the sources):

============================  ======  ======  ======  ======
base topic                    1.15    1.16    1.17    1.18
============================  ======  ======  ======  ======
vehicle_status                1.15    v1      v1      v4
vehicle_command_ack           0       0       0       v1 (same layout)
vehicle_attitude_setpoint     1.15    v0      v0      v1
vehicle_local_position        1.15    v0      v0      v1
everything else               0       0       0       0 (one layout throughout)
============================  ======  ======  ======  ======
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from cyclonedds.idl import IdlStruct

from ddsio.errors import DdsConfigError
from ddsio.px4_msgs.messages import (
    ActuatorMotors,
    OffboardControlMode,
    TimesyncStatus,
    VehicleAngularVelocity,
    VehicleAttitude,
    VehicleAttitudeSetpoint115,
    VehicleAttitudeSetpointV0,
    VehicleAttitudeSetpointV1,
    VehicleCommand,
    VehicleCommandAck,
    VehicleLocalPosition115,
    VehicleLocalPositionV0,
    VehicleLocalPositionV1,
    VehicleOdometry,
    VehicleStatus115,
    VehicleStatusV1,
    VehicleStatusV4,
    VehicleThrustSetpoint,
    VehicleTorqueSetpoint,
    dds_type_name,
)

__all__ = [
    "RELEASES",
    "TOPIC_DIRECTIONS",
    "ActuatorMotors",
    "MessageTypes",
    "OffboardControlMode",
    "TimesyncStatus",
    "VehicleAngularVelocity",
    "VehicleAttitude",
    "VehicleAttitudeSetpoint115",
    "VehicleAttitudeSetpointV0",
    "VehicleAttitudeSetpointV1",
    "VehicleCommand",
    "VehicleCommandAck",
    "VehicleLocalPosition115",
    "VehicleLocalPositionV0",
    "VehicleLocalPositionV1",
    "VehicleOdometry",
    "VehicleStatus115",
    "VehicleStatusV1",
    "VehicleStatusV4",
    "VehicleThrustSetpoint",
    "VehicleTorqueSetpoint",
    "dds_type_name",
    "message_types",
    "validate_release",
]

MessageTypes = Mapping[str, tuple[type[IdlStruct], int]]

#: The PX4 releases whose layouts are known, oldest first.
RELEASES = ("1.15", "1.16", "1.17", "1.18")

#: Which way each topic flows, as PX4's dds_topics.yaml lists it: "in" = PX4 subscribes.
TOPIC_DIRECTIONS: Mapping[str, str] = MappingProxyType({
    "actuator_motors": "in",
    "offboard_control_mode": "in",
    "vehicle_command": "in",
    "vehicle_thrust_setpoint": "in",
    "vehicle_torque_setpoint": "in",
    "vehicle_attitude_setpoint": "in",
    "vehicle_status": "out",
    "vehicle_command_ack": "out",
    "vehicle_odometry": "out",
    "vehicle_attitude": "out",
    "vehicle_angular_velocity": "out",
    "vehicle_local_position": "out",
    "timesync_status": "out",
})

# Layouts that never changed between 1.15 and 1.18 (version 0, or unversioned in 1.15).
_STABLE: dict[str, tuple[type[IdlStruct], int]] = {
    "actuator_motors": (ActuatorMotors, 0),
    "offboard_control_mode": (OffboardControlMode, 0),
    "vehicle_command": (VehicleCommand, 0),
    "vehicle_thrust_setpoint": (VehicleThrustSetpoint, 0),
    "vehicle_torque_setpoint": (VehicleTorqueSetpoint, 0),
    "vehicle_odometry": (VehicleOdometry, 0),
    "vehicle_attitude": (VehicleAttitude, 0),
    "vehicle_angular_velocity": (VehicleAngularVelocity, 0),
    "timesync_status": (TimesyncStatus, 0),
}

_CHANGED: dict[str, dict[str, tuple[type[IdlStruct], int]]] = {
    "1.15": {
        "vehicle_status": (VehicleStatus115, 0),
        "vehicle_command_ack": (VehicleCommandAck, 0),
        "vehicle_attitude_setpoint": (VehicleAttitudeSetpoint115, 0),
        "vehicle_local_position": (VehicleLocalPosition115, 0),
    },
    "1.16": {
        "vehicle_status": (VehicleStatusV1, 1),
        "vehicle_command_ack": (VehicleCommandAck, 0),
        "vehicle_attitude_setpoint": (VehicleAttitudeSetpointV0, 0),
        "vehicle_local_position": (VehicleLocalPositionV0, 0),
    },
    "1.18": {
        "vehicle_status": (VehicleStatusV4, 4),
        "vehicle_command_ack": (VehicleCommandAck, 1),
        "vehicle_attitude_setpoint": (VehicleAttitudeSetpointV1, 1),
        "vehicle_local_position": (VehicleLocalPositionV1, 1),
    },
}
_CHANGED["1.17"] = _CHANGED["1.16"]  # 1.17 kept 1.16's layouts of these topics

_REGISTRY: dict[str, MessageTypes] = {
    release: MappingProxyType({**_STABLE, **_CHANGED[release]}) for release in RELEASES
}


def validate_release(release: str) -> str:
    """``release`` if it is one of :data:`RELEASES`.

    Raises
    ------
    DdsConfigError
        Naming the value and the supported releases.
    """
    if release not in _REGISTRY:
        raise DdsConfigError(f"release {release!r} is not supported; choose one of {', '.join(RELEASES)}")
    return release


def message_types(release: str) -> MessageTypes:
    """The message registry of a PX4 release: ``{base_topic: (type, message_version)}``.

    Parameters
    ----------
    release : str
        One of :data:`RELEASES`, e.g. ``"1.16"``.

    Returns
    -------
    Mapping
        Read-only; ``base_topic`` as in :data:`TOPIC_DIRECTIONS` (``"vehicle_status"``),
        ``message_version`` the .msg's ``MESSAGE_VERSION`` (0 for none).

    Raises
    ------
    DdsConfigError
        If ``release`` is not supported.

    Examples
    --------
    >>> message_types("1.18")["vehicle_status"][1]
    4
    """
    return _REGISTRY[validate_release(release)]
