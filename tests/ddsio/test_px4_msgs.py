"""The PX4 message types serialise to PX4's bytes: XCDR1 little-endian, with the padding PX4 writes.

Each layout is checked against a sample packed by hand with ``struct`` (explicit ``x`` pad bytes,
worked out from the .msg field order and XCDR1's rule: a field starts at a multiple of its size,
8-byte fields included) and against the payload size docs/px4_dds.md section 2 lists.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import pytest

from ddsio.errors import DdsConfigError
from ddsio.px4_msgs import (
    RELEASES,
    TOPIC_DIRECTIONS,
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
    message_types,
)

HEADER = b"\x00\x01\x00\x00"  # CDR little-endian, XCDR1, no options


@dataclass(frozen=True)
class Layout:
    cls: type
    size_bytes: int
    fmt: str  # struct format of the payload, pads written out
    values: dict  # field -> value (arrays as lists), in .msg order

    def packed(self) -> bytes:
        flat = []
        for value in self.values.values():
            flat.extend(value if isinstance(value, list) else [value])
        return struct.pack(self.fmt, *flat)


def _status_v1_values(**extra):
    values = dict(timestamp=11, armed_time=12, takeoff_time=13, arming_state=2, latest_arming_reason=3,
                  latest_disarming_reason=4, nav_state_timestamp=15, nav_state_user_intention=14, nav_state=14,
                  executor_in_charge=0, valid_nav_states_mask=0x7FFF, can_set_nav_states_mask=0x3FF,
                  failure_detector_status=128, hil_state=0, vehicle_type=1, failsafe=True,
                  failsafe_and_user_took_over=False, failsafe_defer_state=1, gcs_connection_lost=True,
                  gcs_connection_lost_counter=3, high_latency_data_link_lost=False, is_vtol=False,
                  is_vtol_tailsitter=False, in_transition_mode=False, in_transition_to_fw=False, system_type=2,
                  system_id=1, component_id=1, safety_button_available=True, safety_off=True,
                  power_input_valid=True, usb_connected=False, open_drone_id_system_present=False,
                  open_drone_id_system_healthy=False, parachute_system_present=True,
                  parachute_system_healthy=True, rc_calibration_in_progress=False, calibration_enabled=False,
                  pre_flight_checks_pass=True)
    values.update(extra)
    return values


def _insert_after(values: dict, after: str, new: dict) -> dict:
    out = {}
    for key, value in values.items():
        out[key] = value
        if key == after:
            out.update(new)
    return out


_V1 = _status_v1_values()
_STATUS_115 = _insert_after(_V1, "parachute_system_healthy",
                            {"avoidance_system_required": True, "avoidance_system_valid": False})
_STATUS_V4 = _insert_after({k: v for k, v in _V1.items() if k != "failure_detector_status"}, "executor_in_charge",
                           {"nav_state_display": 14, "accepts_offboard_setpoints": True})
_STATUS_V4 = _insert_after(_STATUS_V4, "parachute_system_healthy", {"traffic_avoidance_system_present": True})

# 1.15 order of the local position, then the version 0/1 order (dist_bottom_valid moved, 3 fields added)
_LPOS_HEAD = dict(timestamp=21, timestamp_sample=20, xy_valid=True, z_valid=True, v_xy_valid=True, v_z_valid=False,
                  x=1.5, y=-2.5, z=-10.0, delta_xy=[0.25, 0.5], xy_reset_counter=1, delta_z=0.75, z_reset_counter=2,
                  vx=0.5, vy=0.25, vz=-1.0, z_deriv=-1.0, delta_vxy=[0.125, 0.0625], vxy_reset_counter=3,
                  delta_vz=0.5, vz_reset_counter=4, ax=0.1, ay=0.2, az=-9.8, heading=1.25, heading_var=0.01,
                  unaided_heading=1.2, delta_heading=0.0, heading_reset_counter=5, heading_good_for_control=True,
                  tilt_var=0.001, xy_global=True, z_global=True, ref_timestamp=22, ref_lat=47.397742,
                  ref_lon=8.545594, ref_alt=488.0)
_LPOS_TAIL = dict(eph=0.5, epv=0.75, evh=0.1, evv=0.2, dead_reckoning=False, vxy_max=12.0, vz_max=3.0,
                  hagl_min=0.5)
_LPOS_115 = {**_LPOS_HEAD, "dist_bottom": 10.0, "dist_bottom_valid": True, "dist_bottom_sensor_bitfield": 1,
             **_LPOS_TAIL, "hagl_max": 50.0}
_LPOS_V0_MID = {"dist_bottom_valid": True, "dist_bottom": 10.0, "dist_bottom_var": 0.04, "delta_dist_bottom": 0.5,
                "dist_bottom_reset_counter": 6, "dist_bottom_sensor_bitfield": 1}
_LPOS_V0 = {**_LPOS_HEAD, **_LPOS_V0_MID, **_LPOS_TAIL, "hagl_max": 50.0}
_LPOS_V1 = {**_LPOS_HEAD, **_LPOS_V0_MID, **_LPOS_TAIL, "hagl_max_z": 50.0, "hagl_max_xy": 40.0}

# The head up to ref_alt, shared by the three local-position formats (offsets in the comments).
_LPOS_HEAD_FMT = ("<QQ????3f2fB3xfB3x"  # 0..52: times, flags, x y z, delta_xy, counter, delta_z, counter
                  "4f2fB3xfB3x"        # 52..88: vx vy vz z_deriv, delta_vxy, counter, delta_vz, counter
                  "3f4fB?2xf??2x"      # 88..128: ax ay az, heading.., counter, good, tilt_var, xy/z_global
                  "Qddf")              # 128..156: ref_timestamp, ref_lat, ref_lon, ref_alt

LAYOUTS = [
    Layout(ActuatorMotors, 68, "<QQH2x12f",
           dict(timestamp=1, timestamp_sample=2, reversible_flags=0b101,
                control=[0.25, 0.5, 0.75, 1.0, -0.5, 0.0] + [math.nan] * 6)),
    Layout(OffboardControlMode, 15, "<Q7?",
           dict(timestamp=123, position=False, velocity=False, acceleration=False, attitude=False,
                body_rate=False, thrust_and_torque=False, direct_actuator=True)),
    Layout(VehicleCommand, 56, "<Q4fddfIBBBxHB?",
           dict(timestamp=7, param1=1.0, param2=6.0, param3=math.nan, param4=math.nan, param5=47.5,
                param6=8.5, param7=math.nan, command=176, target_system=1, target_component=1, source_system=1,
                source_component=1, confirmation=0, from_external=True)),
    Layout(VehicleThrustSetpoint, 28, "<QQ3f", dict(timestamp=1, timestamp_sample=2, xyz=[0.0, 0.0, -0.5])),
    Layout(VehicleTorqueSetpoint, 28, "<QQ3f", dict(timestamp=1, timestamp_sample=2, xyz=[0.1, -0.2, 0.05])),
    Layout(VehicleAttitudeSetpoint115, 54, "<Q4f4f3f??",
           dict(timestamp=5, roll_body=0.1, pitch_body=-0.1, yaw_body=1.5, yaw_sp_move_rate=0.0,
                q_d=[1.0, 0.0, 0.0, 0.0], thrust_body=[0.0, 0.0, -0.6], reset_integral=False,
                fw_control_yaw_wheel=False)),
    Layout(VehicleAttitudeSetpointV0, 42, "<Qf4f3f??",
           dict(timestamp=5, yaw_sp_move_rate=0.25, q_d=[0.5, 0.5, 0.5, 0.5], thrust_body=[0.0, 0.0, -0.6],
                reset_integral=True, fw_control_yaw_wheel=False)),
    Layout(VehicleAttitudeSetpointV1, 40, "<Qf4f3f",
           dict(timestamp=5, yaw_sp_move_rate=0.25, q_d=[0.5, 0.5, 0.5, 0.5], thrust_body=[0.0, 0.0, -0.6])),
    Layout(VehicleOdometry, 114, "<QQB3x3f4fB3x3f3f3f3f3fBb",
           dict(timestamp=3, timestamp_sample=2, pose_frame=1, position=[1.0, 2.0, -3.0], q=[1.0, 0.0, 0.0, 0.0],
                velocity_frame=1, velocity=[0.5, 0.0, -0.25], angular_velocity=[0.1, -0.2, 0.3],
                position_variance=[0.01] * 3, orientation_variance=[0.001] * 3, velocity_variance=[0.02] * 3,
                reset_counter=4, quality=-1)),
    Layout(VehicleAttitude, 49, "<QQ4f4fB",
           dict(timestamp=3, timestamp_sample=2, q=[0.5, -0.5, 0.5, -0.5], delta_q_reset=[0.0] * 4,
                quat_reset_counter=9)),
    Layout(VehicleAngularVelocity, 40, "<QQ3f3f",
           dict(timestamp=3, timestamp_sample=2, xyz=[0.1, -0.2, 0.3], xyz_derivative=[1.0, 2.0, 3.0])),
    Layout(VehicleCommandAck, 25, "<QIBBxxiBxH?",
           dict(timestamp=4, command=400, result=0, result_param1=0, result_param2=-7, target_system=1,
                target_component=1, from_external=False)),
    Layout(TimesyncStatus, 44, "<QB7xQqqI",
           dict(timestamp=5, source_protocol=2, remote_timestamp=1_700_000_000_000_000, observed_offset=-12,
                estimated_offset=-11, round_trip_time=350)),
    Layout(VehicleStatusV1, 80, "<QQQBBB5xQBBBxIIHBB??B?B?????BBB???????????", _V1),
    Layout(VehicleStatus115, 82, "<QQQBBB5xQBBBxIIHBB??B?B?????BBB?????????????", _STATUS_115),
    Layout(VehicleStatusV4, 83, "<QQQBBB5xQBBBB?3xIIBB??B?B?????BBB????????????", _STATUS_V4),
    Layout(VehicleLocalPosition115, 200, _LPOS_HEAD_FMT + "f?B2x4f?3x4f", _LPOS_115),
    Layout(VehicleLocalPositionV0, 212, _LPOS_HEAD_FMT + "?3xfffBB2x4f?3x4f", _LPOS_V0),
    Layout(VehicleLocalPositionV1, 216, _LPOS_HEAD_FMT + "?3xfffBB2x4f?3x5f", _LPOS_V1),
]


@pytest.mark.parametrize("layout", LAYOUTS, ids=[layout.cls.__name__ for layout in LAYOUTS])
def test_serialises_to_the_hand_packed_bytes(layout):
    assert set(layout.values) == {f for f in layout.cls.__dataclass_fields__}, "the sample must set every field"
    expected = layout.packed()
    assert len(expected) == layout.size_bytes == struct.calcsize(layout.fmt)
    wire = layout.cls(**layout.values).serialize()
    assert wire[:4] == HEADER
    assert wire[4:] == expected, f"first difference at payload byte {_first_difference(wire[4:], expected)}"
    assert layout.cls.deserialize(HEADER + expected).serialize() == wire


def _first_difference(a: bytes, b: bytes) -> int:
    return next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))


@pytest.mark.parametrize("layout", LAYOUTS, ids=[layout.cls.__name__ for layout in LAYOUTS])
def test_type_name_is_ros2_mangled(layout):
    name = layout.cls.__name__.removesuffix("115").removesuffix("V0").removesuffix("V1").removesuffix("V4")
    assert dds_type_name(layout.cls) == f"px4_msgs::msg::dds_::{name}_"


def test_every_layout_is_checked_here():
    registered = {cls for release in RELEASES for cls, _version in message_types(release).values()}
    assert registered == {layout.cls for layout in LAYOUTS}


def test_final_keyless_and_xcdr1_by_default():
    for layout in LAYOUTS:
        name = layout.cls.__name__
        assert layout.cls.__idl_annotations__["extensibility"] == "final", name
        assert layout.cls().serialize()[:2] == b"\x00\x01", name  # XCDR1 LE, not XCDR2 (00 07 / 00 09)
        layout.cls.__idl__.populate()
        assert layout.cls.__idl__.keyless, f"{name} has a key; the agent's topics are NO_KEY"


# --------------------------------------------------------------------------- the registry


@pytest.mark.parametrize(("release", "status", "status_version", "ack_version"), [
    ("1.15", VehicleStatus115, 0, 0),
    ("1.16", VehicleStatusV1, 1, 0),
    ("1.17", VehicleStatusV1, 1, 0),
    ("1.18", VehicleStatusV4, 4, 1),
])
def test_registry_per_release(release, status, status_version, ack_version):
    types = message_types(release)
    assert types["vehicle_status"] == (status, status_version)
    assert types["vehicle_command_ack"] == (VehicleCommandAck, ack_version)
    for base in ("actuator_motors", "offboard_control_mode", "vehicle_command", "vehicle_odometry",
                 "vehicle_attitude", "vehicle_angular_velocity"):
        assert types[base][1] == 0, base  # no suffix up to 1.18
    assert set(types) == set(TOPIC_DIRECTIONS)


def test_1_16_and_1_17_share_layouts():
    assert message_types("1.16") == message_types("1.17")


def test_registry_is_read_only():
    with pytest.raises(TypeError):
        message_types("1.16")["actuator_motors"] = (ActuatorMotors, 3)  # type: ignore[index]


def test_unknown_release_is_named():
    with pytest.raises(DdsConfigError, match=r"release '1\.14' is not supported; choose one of 1\.15, 1\.16"):
        message_types("1.14")
