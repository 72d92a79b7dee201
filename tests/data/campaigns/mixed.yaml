# Small mixed campaign for the tests: both models, random reference, faults with ramps,
# learning rate and allocator; gyro noise on the rigid body.
base:
  vehicle: hex_x
  model: linear
  rate_hz: 100
  duration_s: 4
  reference_model:
    continuous_A: [[-5.0, -2.0, 0.0], [2.0, -5.0, 0.0], [0.0, 0.0, -2.0]]
  reference:
    type: sine
    amplitude_deg_s: [10, 10, 10]
    frequency_hz: [0.5, 0.4, 0.3]
    phase_rad: [0.0, 0.5, 1.0]
  effectiveness: [1, 0.9, 1, 1, 0.95, 1]
  faults:
    - {time_s: 0.5, motor: 2, effectiveness: 0.7, ramp_s: 0.3}
  adaptation:
    enabled: true
    eta0: max
    R: 1.0
  simulation:
    physics_rate_hz: 500
    gyro_noise_deg_s: 0.2
    seed: 7
chunk_size: 5
metrics:
  recovery_threshold_deg_s: 3.0
  error_bound_deg_s: 40.0
grid:
  model: [linear, rigid_body]
  allocator: [adaptive, pseudo_inverse]
random:
  count: 4
  seed: 11
  axes:
    fault_motor: {integers: [1, 6]}
    fault_effectiveness: {uniform: [0.3, 1.0]}
    fault_time_s: {uniform: [0.5, 3.0]}
    fault_ramp_s: {choice: [0.0, 0.4]}
    reference_amplitude_deg_s: {uniform: [2.0, 30.0]}
    reference_frequency_hz: {uniform: [0.1, 1.0]}
    eta0_fraction: {uniform: [0.05, 0.99]}
