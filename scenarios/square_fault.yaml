# Where adaptation matters (docs/reference.md section 2): a square-wave command flipping every
# 20 s and a mid-run fault on motor 3. Compare with adaptation.enabled: false.
vehicle: paper_hexacopter
model: linear
rate_hz: 10
duration_s: 200
reference_model:
  continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
reference:
  type: square
  amplitude_deg_s: [5, 5, 5]
  frequency_hz: [0.025, 0.025, 0.025]
effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
faults:
  - {time_s: 100.0, motor: 3, effectiveness: 0.4}
adaptation:
  enabled: true
  eta0: max
  R: 1.0
