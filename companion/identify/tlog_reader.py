"""MAVLink telemetry logs (``.tlog``): rates, motor outputs and specific force from the vehicle's stream.

- Rates: ``HIGHRES_IMU`` (``xgyro..zgyro``, rad/s, ``time_usec``; its ``zacc`` as the specific force when
  ``fields_updated`` says so) when the log has it, else ``ATTITUDE`` (``rollspeed..yawspeed``,
  ``time_boot_ms``). Both are body FRD in MAVLink. Only the vehicle's messages count: the system that
  sent the first of them.
- Outputs, from the message that pairs with the most rate samples (ties in this order):
  ``ACTUATOR_OUTPUT_STATUS`` (what the vehicle applied: ``actuator[i]`` of motor i + 1; 0..1 when
  every value is, as the SITL stub sends them, else PWM in us),
  ``SERVO_OUTPUT_RAW`` (PWM in us of channels 1..16), ``SET_ACTUATOR_CONTROL_TARGET`` to the vehicle
  (group 0, 0..1: what a companion commanded). PWM spans ``MOT_PWM_MIN``..``MOT_PWM_MAX`` when the log's
  ``PARAM_VALUE`` messages give them (ArduPilot), else 1000..2000 us.
- Each rate sample is paired with the output stamped nearest to it within half a sample period (all
  times are the vehicle's boot clock); thrust is linear in the command (the stub's mapping, ArduPilot's
  ``MOT_THST_EXPO`` linearisation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavio.tlog import read_tlog

from .log import FlightLog, LogError, checked_flight, nearest_samples

_PWM_RANGE_US = (1000.0, 2000.0)
_ZACC_UPDATED = 0b100  # HIGHRES_IMU.fields_updated bit of zacc
_OUTPUTS = ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW", "SET_ACTUATOR_CONTROL_TARGET")


class TlogReader:
    name = "tlog"

    def read(self, path: Path, *, motor_count: int) -> FlightLog:
        vehicle: int | None = None
        rates: dict[str, list[tuple[float, ...]]] = {"HIGHRES_IMU": [], "ATTITUDE": []}
        # (system, time, values): the sender for the vehicle's own outputs, the target for a command.
        outputs: dict[str, list[tuple[int, float, list[float]]]] = {name: [] for name in _OUTPUTS}
        params: dict[str, float] = {}
        for _, msg in read_tlog(path):
            kind = msg.get_type()
            if kind in rates:
                if vehicle is None:
                    vehicle = msg.get_srcSystem()
                if msg.get_srcSystem() != vehicle:
                    continue
                if kind == "HIGHRES_IMU":
                    zacc = msg.zacc if msg.fields_updated & _ZACC_UPDATED else np.nan
                    rates[kind].append((msg.time_usec * 1e-6, msg.xgyro, msg.ygyro, msg.zgyro, zacc))
                else:
                    rates[kind].append((msg.time_boot_ms * 1e-3, msg.rollspeed, msg.pitchspeed, msg.yawspeed,
                                        np.nan))
            elif kind == "ACTUATOR_OUTPUT_STATUS":
                outputs[kind].append((msg.get_srcSystem(), msg.time_usec * 1e-6, list(msg.actuator)))
            elif kind == "SERVO_OUTPUT_RAW" and msg.port == 0:
                outputs[kind].append((msg.get_srcSystem(), msg.time_usec * 1e-6,
                                      [getattr(msg, f"servo{i}_raw", 0) or np.nan for i in range(1, 17)]))
            elif kind == "SET_ACTUATOR_CONTROL_TARGET" and msg.group_mlx == 0:
                outputs[kind].append((msg.target_system, msg.time_usec * 1e-6, list(msg.controls)))
            elif kind == "PARAM_VALUE":
                params[str(msg.param_id).split("\x00", 1)[0]] = float(msg.param_value)
        rates_field = "HIGHRES_IMU" if len(rates["HIGHRES_IMU"]) >= 2 else "ATTITUDE"
        samples = np.array(rates[rates_field], dtype=float).reshape(-1, 5)
        if samples.shape[0] < 2:
            raise LogError(f"{path}: no ATTITUDE or HIGHRES_IMU messages: the log has no body rates")
        ours = {name: [(t, v) for system, t, v in outputs[name] if system == vehicle] for name in _OUTPUTS}
        found = [name for name in _OUTPUTS if ours[name]]
        if not found:
            raise LogError(f"{path}: no ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW or SET_ACTUATOR_CONTROL_TARGET "
                           "messages: the log has no motor outputs")
        t_s = samples[:, 0]
        period_s = float(np.median(np.diff(np.unique(t_s)))) if np.unique(t_s).size > 1 else 1.0
        paired = {}
        for name in found:
            stamps = np.array([t for t, _ in ours[name]])
            values = np.array([v for _, v in ours[name]], dtype=float)
            if values.shape[1] < motor_count:
                raise LogError(f"{path}: {name} carries {values.shape[1]} outputs, the frame has {motor_count} motors")
            values = values[:, :motor_count]
            if name == "SET_ACTUATOR_CONTROL_TARGET" or (name == "ACTUATOR_OUTPUT_STATUS"
                                                         and np.nanmax(np.abs(values)) <= 1.0):
                low, high = 0.0, 1.0
            else:
                low = params.get("MOT_PWM_MIN") or _PWM_RANGE_US[0]
                high = params.get("MOT_PWM_MAX") or _PWM_RANGE_US[1]
            paired[name] = (nearest_samples(t_s, stamps, values, tolerance_s=0.5 * period_s) - low) / (high - low)
        # The source that gives the most samples an output (the stub reports what it applied at 50 Hz
        # at most, the companion's commands go with every sample); ties in the order above.
        source = max(found, key=lambda name: int(np.all(np.isfinite(paired[name]), axis=1).sum()))
        motors = paired[source]
        zacc = samples[:, 4]
        return checked_flight(
            path=path, format=self.name, t_s=t_s, rates_rad_s=samples[:, 1:4], motors_norm=motors,
            motor_thrust="linear", specific_force_z_m_s2=zacc if np.any(np.isfinite(zacc)) else None,
            sources={"rates": rates_field, "outputs": source,
                     "specific_force": "HIGHRES_IMU.zacc" if np.any(np.isfinite(zacc)) else "none"},
            rates_field=rates_field,
        )
