# Every single-motor fault from 100 % down to 30 % of effectiveness, at three fault times, on
# both hexacopters, both plant models and both allocation forms (the paper's moments; moments and
# collective thrust), adaptive allocation against the pseudo-inverse baseline:
# 2 vehicles x 2 models x 2 forms x 6 motors x 15 levels x 3 times x 2 allocators = 4320 cases
# of 60 s at 100 Hz. eta0: auto (half the bound (19) for moments, just under (19') with thrust).
# The command is a square wave (5 deg/s on every axis, flipping every 5 s): with a constant
# command an integrator plant reaches steady state whatever the allocator (docs/campaigns.md).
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
    eta0: auto
    R: 1.0
chunk_size: 540
metrics:
  recovery_threshold_deg_s: 0.5
  recovery_hold_s: 10.0
  error_bound_deg_s: 2.0
fault:
  ramp_s: 0.0
grid:
  vehicle: [paper_hexacopter, hex_x]
  model: [linear, rigid_body]
  fault_motor: [1, 2, 3, 4, 5, 6]
  fault_effectiveness: [1.0, 0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3]
  fault_time_s: [10.0, 25.0, 40.0]
  allocator: [adaptive, pseudo_inverse]
  allocation_axes: [moments, moments_and_thrust]
