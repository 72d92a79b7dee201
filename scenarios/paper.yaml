# Section IV of Sisson et al.: the Table I hexacopter at 10 Hz, constant 5 deg/s on every
# axis, motors 2, 3, 4 and 6 degraded by 20, 30, 10 and 10 %.
# The paper's eta0 = 8.3585e5 lies 0.11 % above the bound (19) recomputed with the paper's
# own conventions (8.349e5, docs/reference.md section 1), so it needs the explicit override;
# "eta0: max" gives the same behaviour to plotting accuracy without it.
vehicle: paper_hexacopter
model: linear
rate_hz: 10
duration_s: 60
reference_model:
  continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
reference:
  type: constant
  value_deg_s: [5, 5, 5]
effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
adaptation:
  enabled: true
  eta0: 8.3585e5
  eta0_override: true
  R: 1.0
