# 10,000 linear cases of 60 s at 100 Hz: seeded random single-motor faults (motor, size, time,
# ramp) under random square-wave commands (amplitude, frequency) and learning rates, on both
# hexacopters, adaptive against pseudo-inverse. 2 vehicles x 2 allocators x 2500 draws.
base:
  vehicle: paper_hexacopter
  model: linear
  rate_hz: 100
  duration_s: 60
  reference_model:
    continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
  reference:
    type: square
    amplitude_deg_s: [5, 5, 5]
    frequency_hz: [0.1, 0.1, 0.1]
  adaptation:
    enabled: true
    eta0: max
    R: 1.0
chunk_size: 1250
metrics:
  recovery_threshold_deg_s: 0.5
  recovery_hold_s: 10.0
  error_bound_deg_s: 5.0
grid:
  vehicle: [paper_hexacopter, hex_x]
  allocator: [adaptive, pseudo_inverse]
random:
  count: 2500
  seed: 2026
  axes:
    fault_motor: {integers: [1, 6]}
    fault_effectiveness: {uniform: [0.3, 1.0]}
    fault_time_s: {uniform: [5.0, 50.0]}
    fault_ramp_s: {choice: [0.0, 1.0, 5.0]}
    reference_amplitude_deg_s: {uniform: [1.0, 20.0]}
    reference_frequency_hz: {uniform: [0.02, 0.5]}
    eta0_fraction: {uniform: [0.1, 0.99]}
