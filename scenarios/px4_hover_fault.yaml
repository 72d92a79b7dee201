# PX4 1.15+ beside the companion (output px4-dds, sitl-stub --autopilot px4, companion demo --autopilot px4):
# hex_x hovering at 100 Hz, the rate of PX4's stock vehicle_odometry export, with the outdoor_hover
# environment; motor 1 drops to 65 % at t = 5 s. The companion flies attitude and thrust (the attitude
# setpoints come from a planner), so the reference below is not flown: the reference model only shapes the
# attitude loop's rate setpoint, fast enough not to slow that loop (40 ms roll and pitch, 100 ms yaw).
vehicle: hex_x
model: rigid_body
rate_hz: 100
duration_s: 20
reference_model:
  continuous_A: [[-25.0, 0.0, 0.0], [0.0, -25.0, 0.0], [0.0, 0.0, -10.0]]
reference:
  type: constant
  value_deg_s: [0, 0, 0]
faults:
  - {time_s: 5.0, motor: 1, effectiveness: 0.65}
allocation:
  allocator: adaptive
  axes: moments_and_thrust
adaptation:
  enabled: true
  eta0: auto
  R: 1.0
simulation:
  environment: outdoor_hover
