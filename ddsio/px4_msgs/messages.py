"""PX4 uORB messages as DDS types: cyclonedds-python ``IdlStruct`` classes, one per wire layout.

Every class is final (``@final``: plain XCDR1, no DHEADER), keyless (the XRCE agent creates
NO_KEY topics) and named as ROS 2 names the type: ``px4_msgs::msg::dds_::<Name>_``. Fields are
in .msg order; cyclonedds inserts the XCDR1 alignment padding PX4 writes with its memcpy
serialiser (8-byte fields on 8-byte offsets). Sizes (the payload after the 4-byte ``00 01 00 00``
encapsulation header) are checked in tests/ddsio/test_px4_msgs.py against ``struct.pack``.

Units and frames, as PX4 documents them in the .msg comments:

* time: ``timestamp``/``timestamp_sample`` in microseconds since PX4 boot. Send 0 and PX4 stamps
  the sample on arrival (docs/px4_dds.md section 5);
* body frame FRD (forward, right, down); earth frame NED (north, east, down);
* quaternions Hamilton, ordered (w, x, y, z), rotating FRD body to the reference (NED) frame;
* angular rates rad/s, angular accelerations rad/s^2, positions m, velocities m/s;
* thrust and torque setpoints normalised to [-1, 1] in FRD.

Sources (docs/px4_dds.md section 2 has the table per release): the PX4/px4_msgs tags v1.15.4
(a1045ec), v1.16.0 (392e831), v1.17.0 (86d8239) and branch release/1.18 (598c7aa), and the PX4-Autopilot
``msg/`` files at the commits named in each class.
"""

# No "from __future__ import annotations": cyclonedds evaluates the field annotations itself, and
# resolves a string annotation such as "t.uint64" as a module path.
import math
from dataclasses import dataclass, field

import cyclonedds.idl.types as t
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final

__all__ = [
    "ActuatorMotors",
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
]

_PREFIX = "px4_msgs.msg.dds_."  # cyclonedds turns "." into "::" (px4_msgs::msg::dds_::Name_)


def dds_type_name(cls: type[IdlStruct]) -> str:
    """The DDS type name of a message class, e.g. ``px4_msgs::msg::dds_::ActuatorMotors_``."""
    return cls.__idl_typename__.replace(".", "::")


def _nan(n: int) -> list[float]:
    return [math.nan] * n


def _zeros(n: int) -> list[float]:
    return [0.0] * n


# --------------------------------------------------------------------------- companion -> PX4


@dataclass
@final
class ActuatorMotors(IdlStruct, typename=_PREFIX + "ActuatorMotors_"):
    """Per-motor commands (``fmu/in/actuator_motors``), 68 B; the same layout in 1.15 to 1.18.

    ``control[i]`` is normalised thrust: [0, 1] for a motor whose bit is clear in
    ``reversible_flags`` (< 0 maps to NaN), [-1, 1] for a reversible one. NaN stops the motor
    (disarmed output); 0.0 is the minimum (idle) output. Unused channels: NaN.

    Source: ``msg/versioned/ActuatorMotors.msg`` @01b8d51 (MESSAGE_VERSION 0; unversioned in 1.15).
    """

    ACTUATOR_FUNCTION_MOTOR1 = 101
    NUM_CONTROLS = 12

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    reversible_flags: t.uint16 = 0
    control: t.array[t.float32, 12] = field(default_factory=lambda: _nan(12))


@dataclass
@final
class OffboardControlMode(IdlStruct, typename=_PREFIX + "OffboardControlMode_"):
    """Offboard heartbeat and mode flags (``fmu/in/offboard_control_mode``), 15 B, unversioned.

    For per-motor control only ``direct_actuator`` is true; PX4 drops out of offboard when no
    sample arrived for ``COM_OF_LOSS_T`` (1 s by default).

    Source: ``msg/OffboardControlMode.msg`` @88be867.
    """

    timestamp: t.uint64 = 0
    position: bool = False
    velocity: bool = False
    acceleration: bool = False
    attitude: bool = False
    body_rate: bool = False
    thrust_and_torque: bool = False
    direct_actuator: bool = False


@dataclass
@final
class VehicleCommand(IdlStruct, typename=_PREFIX + "VehicleCommand_"):
    """A MAVLink-style command (``fmu/in/vehicle_command``), 56 B; version 0 in 1.16 to 1.18.

    Offboard: ``command=176, param1=1, param2=6``; arm: ``command=400, param1=1`` (0 disarms).
    Unused parameters are NaN by convention.

    Source: ``msg/versioned/VehicleCommand.msg`` @fbad002.
    """

    VEHICLE_CMD_DO_SET_MODE = 176
    VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
    VEHICLE_CMD_SET_NAV_STATE = 100001
    ARMING_ACTION_DISARM = 0
    ARMING_ACTION_ARM = 1
    PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6

    timestamp: t.uint64 = 0
    param1: t.float32 = math.nan
    param2: t.float32 = math.nan
    param3: t.float32 = math.nan
    param4: t.float32 = math.nan
    param5: t.float64 = math.nan
    param6: t.float64 = math.nan
    param7: t.float32 = math.nan
    command: t.uint32 = 0
    target_system: t.uint8 = 1
    target_component: t.uint8 = 1
    source_system: t.uint8 = 1
    source_component: t.uint16 = 1
    confirmation: t.uint8 = 0
    from_external: bool = True


@dataclass
@final
class VehicleThrustSetpoint(IdlStruct, typename=_PREFIX + "VehicleThrustSetpoint_"):
    """Collective thrust (``fmu/in/vehicle_thrust_setpoint``), 28 B, unversioned.

    ``xyz`` normalised [-1, 1] along the FRD body axes (a multirotor hovers at ``[0, 0, -T]``);
    NaN stops the motors acting on that axis.

    Source: ``msg/VehicleThrustSetpoint.msg`` @07be725.
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xyz: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))


@dataclass
@final
class VehicleTorqueSetpoint(IdlStruct, typename=_PREFIX + "VehicleTorqueSetpoint_"):
    """Body torque (``fmu/in/vehicle_torque_setpoint``), 28 B, unversioned.

    ``xyz`` normalised [-1, 1] about the FRD body axes.

    Source: the 1.15-1.18 layout of docs/px4_dds.md section 2 (the thrust setpoint's shape);
    ``msg/VehicleTorqueSetpoint.msg`` @2d52733 is longer (four more ``float32[3]``), from a firmware
    of UNVERIFIED release.
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xyz: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))


@dataclass
@final
class VehicleAttitudeSetpoint115(IdlStruct, typename=_PREFIX + "VehicleAttitudeSetpoint_"):
    """Attitude and thrust setpoint, PX4 1.15 layout (unversioned), 54 B.

    ``roll_body``/``pitch_body``/``yaw_body`` rad (NED Euler angles), ``yaw_sp_move_rate`` rad/s,
    ``q_d`` desired attitude (w, x, y, z) FRD -> NED, ``thrust_body`` normalised [-1, 1] FRD.

    Source: docs.px4.io/v1.15 msg_docs VehicleAttitudeSetpoint (generated from the 1.15 source).
    """

    timestamp: t.uint64 = 0
    roll_body: t.float32 = math.nan
    pitch_body: t.float32 = math.nan
    yaw_body: t.float32 = math.nan
    yaw_sp_move_rate: t.float32 = 0.0
    q_d: t.array[t.float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    thrust_body: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))
    reset_integral: bool = False
    fw_control_yaw_wheel: bool = False


@dataclass
@final
class VehicleAttitudeSetpointV0(IdlStruct, typename=_PREFIX + "VehicleAttitudeSetpoint_"):
    """Attitude and thrust setpoint, version 0 (PX4 1.16, 1.17), 42 B: 1.15 less the Euler angles.

    Source: ``msg/versioned/VehicleAttitudeSetpoint.msg`` @1009c6e (MESSAGE_VERSION 0);
    docs.px4.io/v1.16 msg_docs VehicleAttitudeSetpoint.
    """

    timestamp: t.uint64 = 0
    yaw_sp_move_rate: t.float32 = 0.0
    q_d: t.array[t.float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    thrust_body: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))
    reset_integral: bool = False
    fw_control_yaw_wheel: bool = False


@dataclass
@final
class VehicleAttitudeSetpointV1(IdlStruct, typename=_PREFIX + "VehicleAttitudeSetpoint_"):
    """Attitude and thrust setpoint, version 1 (PX4 1.18), 40 B: version 0 less the two flags.

    Source: ``msg/translation_node/translations/translation_vehicle_attitude_setpoint_v1.h``
    @593755e; docs.px4.io/main msg_docs VehicleAttitudeSetpoint (MESSAGE_VERSION 1).
    """

    timestamp: t.uint64 = 0
    yaw_sp_move_rate: t.float32 = 0.0
    q_d: t.array[t.float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    thrust_body: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))


# --------------------------------------------------------------------------- PX4 -> companion


@dataclass
@final
class VehicleOdometry(IdlStruct, typename=_PREFIX + "VehicleOdometry_"):
    """Estimator odometry (``fmu/out/vehicle_odometry``, <= 100 Hz by default), 114 B, version 0.

    ``position`` m and ``velocity`` m/s in the frames given by ``pose_frame``/``velocity_frame``
    (1: NED); ``q`` (w, x, y, z) FRD body -> reference frame; ``angular_velocity`` rad/s in the FRD
    body frame; variances m^2, rad^2, m^2/s^2. NaN marks an invalid quantity.

    Source: ``msg/versioned/VehicleOdometry.msg`` @3affad8 (MESSAGE_VERSION 0; unversioned in 1.15).
    """

    POSE_FRAME_UNKNOWN = 0
    POSE_FRAME_NED = 1
    POSE_FRAME_FRD = 2
    VELOCITY_FRAME_UNKNOWN = 0
    VELOCITY_FRAME_NED = 1
    VELOCITY_FRAME_FRD = 2
    VELOCITY_FRAME_BODY_FRD = 3

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    pose_frame: t.uint8 = 1
    position: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    q: t.array[t.float32, 4] = field(default_factory=lambda: _nan(4))
    velocity_frame: t.uint8 = 1
    velocity: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    angular_velocity: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    position_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    orientation_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    velocity_variance: t.array[t.float32, 3] = field(default_factory=lambda: _nan(3))
    reset_counter: t.uint8 = 0
    quality: t.int8 = 0


@dataclass
@final
class VehicleAttitude(IdlStruct, typename=_PREFIX + "VehicleAttitude_"):
    """Estimated attitude (``fmu/out/vehicle_attitude``, 50 Hz by default), 49 B, version 0.

    ``q`` (w, x, y, z) rotates FRD body to NED; ``delta_q_reset`` is the change at the last reset.

    Source: ``msg/versioned/VehicleAttitude.msg`` @0b8496e.
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    q: t.array[t.float32, 4] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    delta_q_reset: t.array[t.float32, 4] = field(default_factory=lambda: _zeros(4))
    quat_reset_counter: t.uint8 = 0


@dataclass
@final
class VehicleAngularVelocity(IdlStruct, typename=_PREFIX + "VehicleAngularVelocity_"):
    """Body rates (``fmu/out/vehicle_angular_velocity``; not exported by default), 40 B, version 0.

    ``xyz`` bias-corrected rad/s about the FRD body axes, ``xyz_derivative`` rad/s^2.

    Source: ``msg/versioned/VehicleAngularVelocity.msg`` @50c90af.
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xyz: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))
    xyz_derivative: t.array[t.float32, 3] = field(default_factory=lambda: _zeros(3))


@dataclass
@final
class VehicleCommandAck(IdlStruct, typename=_PREFIX + "VehicleCommandAck_"):
    """Command result (``fmu/out/vehicle_command_ack``), 25 B; version 0 to 1.17, 1 in 1.18.

    Versions 0 and 1 share the field layout (1 only added result constants), so one class serves
    both; the topic name differs (``_v1`` suffix in 1.18).

    Sources: ``msg/px4_msgs_old/msg/VehicleCommandAckV0.msg`` @2c9fc03,
    ``msg/versioned/VehicleCommandAck.msg`` @32cb89f (MESSAGE_VERSION 1).
    """

    VEHICLE_CMD_RESULT_ACCEPTED = 0
    VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED = 1
    VEHICLE_CMD_RESULT_DENIED = 2
    VEHICLE_CMD_RESULT_UNSUPPORTED = 3
    VEHICLE_CMD_RESULT_FAILED = 4
    VEHICLE_CMD_RESULT_IN_PROGRESS = 5
    VEHICLE_CMD_RESULT_CANCELLED = 6

    timestamp: t.uint64 = 0
    command: t.uint32 = 0
    result: t.uint8 = 0
    result_param1: t.uint8 = 0
    result_param2: t.int32 = 0
    target_system: t.uint8 = 0
    target_component: t.uint16 = 0
    from_external: bool = False


@dataclass
@final
class TimesyncStatus(IdlStruct, typename=_PREFIX + "TimesyncStatus_"):
    """XRCE time-sync state (``fmu/out/timesync_status``, 10 Hz), 44 B, unversioned.

    ``remote_timestamp`` µs (agent clock), ``observed_offset``/``estimated_offset`` µs,
    ``round_trip_time`` µs; ``source_protocol`` 2 is DDS.

    Source: ``msg/TimesyncStatus.msg`` as in a px4_msgs copy (Askari-Defense-Master/px4_msgs
    @b901f21) up to ``round_trip_time``; that copy has three more fields after it (docs/px4_dds.md
    section 2).
    """

    SOURCE_PROTOCOL_UNKNOWN = 0
    SOURCE_PROTOCOL_MAVLINK = 1
    SOURCE_PROTOCOL_DDS = 2

    timestamp: t.uint64 = 0
    source_protocol: t.uint8 = 0
    remote_timestamp: t.uint64 = 0
    observed_offset: t.int64 = 0
    estimated_offset: t.int64 = 0
    round_trip_time: t.uint32 = 0


@dataclass
@final
class VehicleStatusV1(IdlStruct, typename=_PREFIX + "VehicleStatus_"):
    """Commander state, version 1 (``fmu/out/vehicle_status_v1``; PX4 1.16, 1.17), 80 B.

    Times µs since boot. Offboard direct control wants ``nav_state == NAVIGATION_STATE_OFFBOARD``
    and ``arming_state == ARMING_STATE_ARMED``.

    Source: ``msg/px4_msgs_old/msg/VehicleStatusV1.msg`` @1cb1bd7 (MESSAGE_VERSION 1).
    """

    ARMING_STATE_DISARMED = 1
    ARMING_STATE_ARMED = 2
    NAVIGATION_STATE_OFFBOARD = 14
    FAILURE_MOTOR = 128
    VEHICLE_TYPE_ROTARY_WING = 1

    timestamp: t.uint64 = 0
    armed_time: t.uint64 = 0
    takeoff_time: t.uint64 = 0
    arming_state: t.uint8 = 1
    latest_arming_reason: t.uint8 = 0
    latest_disarming_reason: t.uint8 = 0
    nav_state_timestamp: t.uint64 = 0
    nav_state_user_intention: t.uint8 = 0
    nav_state: t.uint8 = 0
    executor_in_charge: t.uint8 = 0
    valid_nav_states_mask: t.uint32 = 0
    can_set_nav_states_mask: t.uint32 = 0
    failure_detector_status: t.uint16 = 0
    hil_state: t.uint8 = 0
    vehicle_type: t.uint8 = 1
    failsafe: bool = False
    failsafe_and_user_took_over: bool = False
    failsafe_defer_state: t.uint8 = 0
    gcs_connection_lost: bool = False
    gcs_connection_lost_counter: t.uint8 = 0
    high_latency_data_link_lost: bool = False
    is_vtol: bool = False
    is_vtol_tailsitter: bool = False
    in_transition_mode: bool = False
    in_transition_to_fw: bool = False
    system_type: t.uint8 = 2
    system_id: t.uint8 = 1
    component_id: t.uint8 = 1
    safety_button_available: bool = False
    safety_off: bool = True
    power_input_valid: bool = True
    usb_connected: bool = False
    open_drone_id_system_present: bool = False
    open_drone_id_system_healthy: bool = False
    parachute_system_present: bool = False
    parachute_system_healthy: bool = False
    rc_calibration_in_progress: bool = False
    calibration_enabled: bool = False
    pre_flight_checks_pass: bool = True


@dataclass
@final
class VehicleStatus115(IdlStruct, typename=_PREFIX + "VehicleStatus_"):
    """Commander state, PX4 1.15 layout (unversioned, ``fmu/out/vehicle_status``), 82 B.

    Version 1's fields plus ``avoidance_system_required``/``avoidance_system_valid`` after the
    parachute flags (removed in 1.16).

    Sources: ``msg/versioned/VehicleStatus.msg`` @22f221c (the layout before version 1, with the
    avoidance flags); a ``ros2 interface show`` of PX4 v1.15.4's px4_msgs (third-party notes).
    """

    ARMING_STATE_DISARMED = 1
    ARMING_STATE_ARMED = 2
    NAVIGATION_STATE_OFFBOARD = 14
    FAILURE_MOTOR = 128
    VEHICLE_TYPE_ROTARY_WING = 1

    timestamp: t.uint64 = 0
    armed_time: t.uint64 = 0
    takeoff_time: t.uint64 = 0
    arming_state: t.uint8 = 1
    latest_arming_reason: t.uint8 = 0
    latest_disarming_reason: t.uint8 = 0
    nav_state_timestamp: t.uint64 = 0
    nav_state_user_intention: t.uint8 = 0
    nav_state: t.uint8 = 0
    executor_in_charge: t.uint8 = 0
    valid_nav_states_mask: t.uint32 = 0
    can_set_nav_states_mask: t.uint32 = 0
    failure_detector_status: t.uint16 = 0
    hil_state: t.uint8 = 0
    vehicle_type: t.uint8 = 1
    failsafe: bool = False
    failsafe_and_user_took_over: bool = False
    failsafe_defer_state: t.uint8 = 0
    gcs_connection_lost: bool = False
    gcs_connection_lost_counter: t.uint8 = 0
    high_latency_data_link_lost: bool = False
    is_vtol: bool = False
    is_vtol_tailsitter: bool = False
    in_transition_mode: bool = False
    in_transition_to_fw: bool = False
    system_type: t.uint8 = 2
    system_id: t.uint8 = 1
    component_id: t.uint8 = 1
    safety_button_available: bool = False
    safety_off: bool = True
    power_input_valid: bool = True
    usb_connected: bool = False
    open_drone_id_system_present: bool = False
    open_drone_id_system_healthy: bool = False
    parachute_system_present: bool = False
    parachute_system_healthy: bool = False
    avoidance_system_required: bool = False
    avoidance_system_valid: bool = False
    rc_calibration_in_progress: bool = False
    calibration_enabled: bool = False
    pre_flight_checks_pass: bool = True


@dataclass
@final
class VehicleStatusV4(IdlStruct, typename=_PREFIX + "VehicleStatus_"):
    """Commander state, version 4 (``fmu/out/vehicle_status_v4``; PX4 1.18), 83 B.

    Against version 1: ``nav_state_display`` and ``accepts_offboard_setpoints`` after
    ``executor_in_charge``, no ``failure_detector_status`` (read the failure_detector_status topic
    instead), ``traffic_avoidance_system_present`` after the parachute flags.

    Sources: ``msg/translation_node/translations/translation_vehicle_status_v2.h`` @042bed3,
    ``_v3.h`` @1cf10fe, ``_v4.h`` @13df61b (what each version added or removed), and a
    rosidl-generated ``px4_msgs__msg__VehicleStatus`` struct of the v4 message (field order).
    """

    ARMING_STATE_DISARMED = 1
    ARMING_STATE_ARMED = 2
    NAVIGATION_STATE_OFFBOARD = 14
    VEHICLE_TYPE_ROTARY_WING = 1

    timestamp: t.uint64 = 0
    armed_time: t.uint64 = 0
    takeoff_time: t.uint64 = 0
    arming_state: t.uint8 = 1
    latest_arming_reason: t.uint8 = 0
    latest_disarming_reason: t.uint8 = 0
    nav_state_timestamp: t.uint64 = 0
    nav_state_user_intention: t.uint8 = 0
    nav_state: t.uint8 = 0
    executor_in_charge: t.uint8 = 0
    nav_state_display: t.uint8 = 0
    accepts_offboard_setpoints: bool = False
    valid_nav_states_mask: t.uint32 = 0
    can_set_nav_states_mask: t.uint32 = 0
    hil_state: t.uint8 = 0
    vehicle_type: t.uint8 = 1
    failsafe: bool = False
    failsafe_and_user_took_over: bool = False
    failsafe_defer_state: t.uint8 = 0
    gcs_connection_lost: bool = False
    gcs_connection_lost_counter: t.uint8 = 0
    high_latency_data_link_lost: bool = False
    is_vtol: bool = False
    is_vtol_tailsitter: bool = False
    in_transition_mode: bool = False
    in_transition_to_fw: bool = False
    system_type: t.uint8 = 2
    system_id: t.uint8 = 1
    component_id: t.uint8 = 1
    safety_button_available: bool = False
    safety_off: bool = True
    power_input_valid: bool = True
    usb_connected: bool = False
    open_drone_id_system_present: bool = False
    open_drone_id_system_healthy: bool = False
    parachute_system_present: bool = False
    parachute_system_healthy: bool = False
    traffic_avoidance_system_present: bool = False
    rc_calibration_in_progress: bool = False
    calibration_enabled: bool = False
    pre_flight_checks_pass: bool = True


@dataclass
@final
class VehicleLocalPosition115(IdlStruct, typename=_PREFIX + "VehicleLocalPosition_"):
    """Fused local position, PX4 1.15 layout (unversioned, ``fmu/out/vehicle_local_position``), 200 B.

    NED from the EKF origin: ``x, y, z`` m, ``vx, vy, vz`` m/s, ``ax, ay, az`` m/s^2, ``heading``
    rad (-pi..pi); ``ref_lat``/``ref_lon`` deg, ``ref_alt`` m AMSL; ``dist_bottom`` m above ground;
    ``eph, epv`` m and ``evh, evv`` m/s standard deviations; limits m/s and m.

    Source: a ``ros2 interface show`` of PX4 v1.15.4's px4_msgs (third-party notes); UNVERIFIED
    against the v1.15.4 tag itself (docs/px4_dds.md section 2).
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    v_z_valid: bool = False
    x: t.float32 = 0.0
    y: t.float32 = 0.0
    z: t.float32 = 0.0
    delta_xy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    xy_reset_counter: t.uint8 = 0
    delta_z: t.float32 = 0.0
    z_reset_counter: t.uint8 = 0
    vx: t.float32 = 0.0
    vy: t.float32 = 0.0
    vz: t.float32 = 0.0
    z_deriv: t.float32 = 0.0
    delta_vxy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    vxy_reset_counter: t.uint8 = 0
    delta_vz: t.float32 = 0.0
    vz_reset_counter: t.uint8 = 0
    ax: t.float32 = 0.0
    ay: t.float32 = 0.0
    az: t.float32 = 0.0
    heading: t.float32 = 0.0
    heading_var: t.float32 = 0.0
    unaided_heading: t.float32 = 0.0
    delta_heading: t.float32 = 0.0
    heading_reset_counter: t.uint8 = 0
    heading_good_for_control: bool = False
    tilt_var: t.float32 = 0.0
    xy_global: bool = False
    z_global: bool = False
    ref_timestamp: t.uint64 = 0
    ref_lat: t.float64 = math.nan
    ref_lon: t.float64 = math.nan
    ref_alt: t.float32 = math.nan
    dist_bottom: t.float32 = 0.0
    dist_bottom_valid: bool = False
    dist_bottom_sensor_bitfield: t.uint8 = 0
    eph: t.float32 = 0.0
    epv: t.float32 = 0.0
    evh: t.float32 = 0.0
    evv: t.float32 = 0.0
    dead_reckoning: bool = False
    vxy_max: t.float32 = math.inf
    vz_max: t.float32 = math.inf
    hagl_min: t.float32 = math.inf
    hagl_max: t.float32 = math.inf


@dataclass
@final
class VehicleLocalPositionV0(IdlStruct, typename=_PREFIX + "VehicleLocalPosition_"):
    """Fused local position, version 0 (PX4 1.16, 1.17), 212 B.

    Against 1.15: ``dist_bottom_valid`` moved before ``dist_bottom``, and ``dist_bottom_var`` (m^2),
    ``delta_dist_bottom`` (m) and ``dist_bottom_reset_counter`` were added. Units as in
    :class:`VehicleLocalPosition115`.

    Source: ``msg/translation_node/translations/translation_vehicle_local_position_v1.h`` @48953d7
    (version 0 = the common fields in .msg order + ``hagl_max``); UNVERIFIED against the tags.
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    v_z_valid: bool = False
    x: t.float32 = 0.0
    y: t.float32 = 0.0
    z: t.float32 = 0.0
    delta_xy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    xy_reset_counter: t.uint8 = 0
    delta_z: t.float32 = 0.0
    z_reset_counter: t.uint8 = 0
    vx: t.float32 = 0.0
    vy: t.float32 = 0.0
    vz: t.float32 = 0.0
    z_deriv: t.float32 = 0.0
    delta_vxy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    vxy_reset_counter: t.uint8 = 0
    delta_vz: t.float32 = 0.0
    vz_reset_counter: t.uint8 = 0
    ax: t.float32 = 0.0
    ay: t.float32 = 0.0
    az: t.float32 = 0.0
    heading: t.float32 = 0.0
    heading_var: t.float32 = 0.0
    unaided_heading: t.float32 = 0.0
    delta_heading: t.float32 = 0.0
    heading_reset_counter: t.uint8 = 0
    heading_good_for_control: bool = False
    tilt_var: t.float32 = 0.0
    xy_global: bool = False
    z_global: bool = False
    ref_timestamp: t.uint64 = 0
    ref_lat: t.float64 = math.nan
    ref_lon: t.float64 = math.nan
    ref_alt: t.float32 = math.nan
    dist_bottom_valid: bool = False
    dist_bottom: t.float32 = 0.0
    dist_bottom_var: t.float32 = 0.0
    delta_dist_bottom: t.float32 = 0.0
    dist_bottom_reset_counter: t.uint8 = 0
    dist_bottom_sensor_bitfield: t.uint8 = 0
    eph: t.float32 = 0.0
    epv: t.float32 = 0.0
    evh: t.float32 = 0.0
    evv: t.float32 = 0.0
    dead_reckoning: bool = False
    vxy_max: t.float32 = math.inf
    vz_max: t.float32 = math.inf
    hagl_min: t.float32 = math.inf
    hagl_max: t.float32 = math.inf


@dataclass
@final
class VehicleLocalPositionV1(IdlStruct, typename=_PREFIX + "VehicleLocalPosition_"):
    """Fused local position, version 1 (``fmu/out/vehicle_local_position_v1``; PX4 1.18), 216 B.

    Version 0 with ``hagl_max`` split into ``hagl_max_z`` and ``hagl_max_xy`` (m). Units as in
    :class:`VehicleLocalPosition115`.

    Source: ``msg/versioned/VehicleLocalPosition.msg`` @15b82b4 (MESSAGE_VERSION 1).
    """

    timestamp: t.uint64 = 0
    timestamp_sample: t.uint64 = 0
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    v_z_valid: bool = False
    x: t.float32 = 0.0
    y: t.float32 = 0.0
    z: t.float32 = 0.0
    delta_xy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    xy_reset_counter: t.uint8 = 0
    delta_z: t.float32 = 0.0
    z_reset_counter: t.uint8 = 0
    vx: t.float32 = 0.0
    vy: t.float32 = 0.0
    vz: t.float32 = 0.0
    z_deriv: t.float32 = 0.0
    delta_vxy: t.array[t.float32, 2] = field(default_factory=lambda: _zeros(2))
    vxy_reset_counter: t.uint8 = 0
    delta_vz: t.float32 = 0.0
    vz_reset_counter: t.uint8 = 0
    ax: t.float32 = 0.0
    ay: t.float32 = 0.0
    az: t.float32 = 0.0
    heading: t.float32 = 0.0
    heading_var: t.float32 = 0.0
    unaided_heading: t.float32 = 0.0
    delta_heading: t.float32 = 0.0
    heading_reset_counter: t.uint8 = 0
    heading_good_for_control: bool = False
    tilt_var: t.float32 = 0.0
    xy_global: bool = False
    z_global: bool = False
    ref_timestamp: t.uint64 = 0
    ref_lat: t.float64 = math.nan
    ref_lon: t.float64 = math.nan
    ref_alt: t.float32 = math.nan
    dist_bottom_valid: bool = False
    dist_bottom: t.float32 = 0.0
    dist_bottom_var: t.float32 = 0.0
    delta_dist_bottom: t.float32 = 0.0
    dist_bottom_reset_counter: t.uint8 = 0
    dist_bottom_sensor_bitfield: t.uint8 = 0
    eph: t.float32 = 0.0
    epv: t.float32 = 0.0
    evh: t.float32 = 0.0
    evv: t.float32 = 0.0
    dead_reckoning: bool = False
    vxy_max: t.float32 = math.inf
    vz_max: t.float32 = math.inf
    hagl_min: t.float32 = math.inf
    hagl_max_z: t.float32 = math.inf
    hagl_max_xy: t.float32 = math.inf
