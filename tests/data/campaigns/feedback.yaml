# Small campaign over the feedback law and the allocator on the rigid body, a motor fault in each case:
# the paper's reference model, PX4's rate loop and INDI, each with the adaptive allocation, the
# pseudo-inverse (both batched) and PX4's allocator (flown one case at a time). The PX4 gain below
# reaches only the px4_rate cases.
base:
  vehicle: hex_x
  model: rigid_body
  rate_hz: 200
  duration_s: 1.5
  reference_model:
    continuous_A: [[-20, 0, 0], [0, -20, 0], [0, 0, -10]]
  reference:
    type: square
    amplitude_deg_s: [5, 5, 5]
    frequency_hz: [1.0, 1.0, 1.0]
  allocation:
    axes: moments_and_thrust
  controller:
    parameters: {MC_ROLLRATE_P: 0.18}
  adaptation:
    enabled: true
    eta0: auto
    R: 1.0
  simulation:
    gyro_noise_deg_s: 0.1
    seed: 4
chunk_size: 4
metrics:
  recovery_threshold_deg_s: 3.0
  recovery_hold_s: 0.3
  error_bound_deg_s: 60.0
fault:
  time_s: 0.4
  ramp_s: 0.0
grid:
  feedback: [reference_model, px4_rate, indi]
  fault_effectiveness: [0.6]
  allocator: [adaptive, pseudo_inverse, px4]
random:
  count: 1
  seed: 3
  axes:
    fault_motor: {integers: [1, 6]}
