# Sinusoidal rate commands on the paper's hexacopter, different frequency per axis.
vehicle: paper_hexacopter
model: linear
rate_hz: 10
duration_s: 120
reference_model:
  continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
reference:
  type: sine
  amplitude_deg_s: [5, 5, 5]
  frequency_hz: [0.05, 0.03, 0.02]
  phase_rad: [0, 0, 0]
effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
adaptation:
  enabled: true
  eta0: max
  R: 1.0
