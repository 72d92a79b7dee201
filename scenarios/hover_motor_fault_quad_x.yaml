# Hover (zero rate command) on the nonlinear rigid-body plant, quad_x (Iris-class) at 400 Hz; motor 1 drops to 75 %
# at t = 5 s and stays there for 30 s (as ArduPilot's StabilityPatch test does). Thrust is
# allocated with the moments, so the adaptive allocator can cancel the moment that the lost
# share of the hover thrust puts on the body. Compare axes: moments (the paper's form) and
# adaptation.enabled: false (the pseudo-inverse): both spin up.
vehicle: quad_x
model: rigid_body
rate_hz: 400
duration_s: 35
reference_model:                   # the desired response: an autopilot rate loop's bandwidth (PX4's stock
  continuous_A: [[-20, 0, 0], [0, -20, 0], [0, 0, -10]]   # roll/pitch loop is 14-22 rad/s on these frames)
reference:
  type: constant
  value_deg_s: [0, 0, 0]
faults:
  - {time_s: 5.0, motor: 1, effectiveness: 0.75}
allocation:
  allocator: adaptive
  axes: moments_and_thrust
adaptation:
  enabled: true
  eta0: auto
  R: 1.0
simulation:
  accel_noise_m_s2: 0.05           # accelerometer noise on the body-z specific force (EFF_i use it)
