"""PX4 ULog (``.ulg``), read with pyulog.

- Rates: ``vehicle_angular_velocity.xyz[0..2]`` (the rate controller's input, rad/s, FRD), else
  ``sensor_combined.gyro_rad[0..2]``.
- Outputs: ``actuator_motors.control[i]`` (PX4 1.14 and later: normalised thrust 0..1 of motor i + 1),
  else ``actuator_outputs.output[i]`` (PWM in us over ``PWM_MAIN_MIN``..``PWM_MAIN_MAX`` of the log's
  parameters, 1000..2000 without them).
- Specific force: ``sensor_combined.accelerometer_m_s2[2]`` (FRD, about -g in hover).

Times are the topics' ``timestamp`` (us since boot); each rate sample takes the output stamped
nearest to it within half a sample period. Thrust is linear in the command (PX4's ``THR_MDL_FAC``
0 maps thrust linearly to the output).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .log import FlightLog, LogError, checked_flight, nearest_samples

_TOPICS = ["vehicle_angular_velocity", "sensor_combined", "actuator_motors", "actuator_outputs"]
_PWM_RANGE_US = (1000.0, 2000.0)


class UlogReader:
    name = "ulog"

    def read(self, path: Path, *, motor_count: int) -> FlightLog:
        from pyulog import ULog

        try:
            ulog = ULog(str(path), message_name_filter_list=_TOPICS)
        except Exception as exc:  # pyulog raises ULogException, struct.error, IndexError... on bad files
            raise LogError(f"{path}: not a readable ULog file ({type(exc).__name__}: {exc})") from None
        topics = {data.name: data.data for data in ulog.data_list if data.multi_id == 0}
        if "vehicle_angular_velocity" in topics:
            rates_field, rates, columns = "vehicle_angular_velocity", topics["vehicle_angular_velocity"], "xyz"
        elif "sensor_combined" in topics:
            rates_field, rates, columns = "sensor_combined", topics["sensor_combined"], "gyro_rad"
        else:
            raise LogError(f"{path}: no vehicle_angular_velocity or sensor_combined topic: the log has no body rates")
        t_s = rates["timestamp"] * 1e-6
        body = np.column_stack([_field(rates, f"{columns}[{i}]", path, rates_field) for i in range(3)])
        if "actuator_motors" in topics:
            outputs_field, outputs, prefix = "actuator_motors", topics["actuator_motors"], "control"
            low, high = 0.0, 1.0
        elif "actuator_outputs" in topics:
            outputs_field, outputs, prefix = "actuator_outputs", topics["actuator_outputs"], "output"
            params = ulog.initial_parameters
            low = float(params.get("PWM_MAIN_MIN", _PWM_RANGE_US[0]))
            high = float(params.get("PWM_MAIN_MAX", _PWM_RANGE_US[1]))
        else:
            raise LogError(f"{path}: no actuator_motors or actuator_outputs topic: the log has no motor outputs")
        values = np.column_stack([_field(outputs, f"{prefix}[{i}]", path, outputs_field)
                                  for i in range(motor_count)])
        period_s = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
        motors = (nearest_samples(t_s, outputs["timestamp"] * 1e-6, values, tolerance_s=0.5 * period_s)
                  - low) / (high - low)
        force = None
        if "sensor_combined" in topics and "accelerometer_m_s2[2]" in topics["sensor_combined"]:
            combined = topics["sensor_combined"]
            force = nearest_samples(t_s, combined["timestamp"] * 1e-6, combined["accelerometer_m_s2[2]"],
                                    tolerance_s=0.5 * period_s)
        return checked_flight(
            path=path, format=self.name, t_s=t_s, rates_rad_s=body, motors_norm=motors, motor_thrust="linear",
            specific_force_z_m_s2=force,
            sources={"rates": rates_field, "outputs": outputs_field,
                     "specific_force": "sensor_combined.accelerometer_m_s2[2]" if force is not None else "none"},
            rates_field=rates_field,
        )


def _field(data: dict[str, np.ndarray], name: str, path: Path, topic: str) -> np.ndarray:
    if name not in data:
        raise LogError(f"{path}: topic {topic} has no field {name}")
    return np.asarray(data[name], dtype=float)
