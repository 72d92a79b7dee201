# The feedback law as a dimension: the paper's reference model, PX4's rate loop, ArduPilot's rate loop
# and INDI, each behind the adaptive allocation, the pseudo-inverse and the autopilots' allocators
# (PX4's, ArduPilot's AP_MotorsMatrix, Paparazzi's WLS), on hex_x (rigid body, 400 Hz, thrust
# allocated, gyro and accelerometer noise), at hover (rate command 0, as docs/baselines.md), every
# motor losing 20 % or 40 % at 3 s. 4 laws x 5 allocators x 6 motors x 2 sizes = 240 cases of 10 s;
# the 144 cases of the autopilots' allocators (no batch form) fly one at a time through the
# single-run simulator. Figures: docs/campaigns.md.
base:
  vehicle: hex_x
  model: rigid_body
  rate_hz: 400
  duration_s: 10
  reference_model:                 # an autopilot rate loop's bandwidth, as the shipped rigid-body scenarios
    continuous_A: [[-20, 0, 0], [0, -20, 0], [0, 0, -10]]
  reference:
    type: constant
    value_deg_s: [0, 0, 0]
  allocation:
    axes: moments_and_thrust
  adaptation:
    enabled: true
    eta0: auto
    R: 1.0
  simulation:
    gyro_noise_deg_s: 0.1
    accel_noise_m_s2: 0.05
chunk_size: 60
metrics:
  recovery_threshold_deg_s: 2.0
  recovery_hold_s: 2.0
  error_bound_deg_s: 10.0
fault:
  time_s: 3.0
  ramp_s: 0.0
grid:
  feedback: [reference_model, px4_rate, ardupilot_rate, indi]
  allocator: [adaptive, pseudo_inverse, px4, ardupilot, wls]
  fault_motor: [1, 2, 3, 4, 5, 6]
  fault_effectiveness: [0.8, 0.6]
