# Small campaign across both allocation forms (moments; moments and thrust, theta_hat l x 4),
# both allocators and both models, with gyro and accelerometer noise: for the batch tests.
base:
  vehicle: hex_x
  model: rigid_body
  rate_hz: 200
  duration_s: 3
  reference_model:
    continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
  reference:
    type: square
    amplitude_deg_s: [5, 5, 5]
    frequency_hz: [0.5, 0.5, 0.5]
  adaptation:
    enabled: true
    eta0: auto
    R: 1.0
  simulation:
    physics_rate_hz: 1000
    gyro_noise_deg_s: 0.1
    accel_noise_m_s2: 0.05
    seed: 3
chunk_size: 4
metrics:
  recovery_threshold_deg_s: 3.0
  recovery_hold_s: 0.5
  error_bound_deg_s: 60.0
fault:
  time_s: 0.5
  ramp_s: 0.2
grid:
  model: [linear, rigid_body]
  allocator: [adaptive, pseudo_inverse]
  allocation_axes: [moments, moments_and_thrust]
random:
  count: 2
  seed: 5
  axes:
    fault_motor: {integers: [1, 6]}
    fault_effectiveness: {uniform: [0.5, 1.0]}
