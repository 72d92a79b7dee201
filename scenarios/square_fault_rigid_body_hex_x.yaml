# square_fault's command and fault on the nonlinear rigid-body plant at 400 Hz on hex_x: the command
# flips every 20 s, motor 3 drops from 0.7 to 0.4 at 100 s. Moments and thrust are allocated.
vehicle: hex_x
model: rigid_body
rate_hz: 400
duration_s: 200
reference_model:                   # the desired response: an autopilot rate loop's bandwidth (PX4's stock
  continuous_A: [[-20, 0, 0], [0, -20, 0], [0, 0, -10]]   # roll/pitch loop is 14-22 rad/s on these frames)
reference:
  type: square
  amplitude_deg_s: [5, 5, 5]
  frequency_hz: [0.025, 0.025, 0.025]
effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
faults:
  - {time_s: 100.0, motor: 3, effectiveness: 0.4}
allocation:
  allocator: adaptive
  axes: moments_and_thrust
adaptation:
  enabled: true
  eta0: auto
  R: 1.0
