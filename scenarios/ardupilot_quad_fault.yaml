# quad_x (Iris-class) flown by the ArduPilot personality (sitl-stub --autopilot ardupilot): the
# square-wave rate command of ardupilot_hex_fault (within the quad's authority) and motor 1 at 75 %
# half-way through. With four motors the factor table is square: the oracle table is the one table
# that gives the degraded quad its nominal response, and the companion has to find all of it.
# rate_hz is the companion's sample rate: the bridge script sends AAC_SAMP at 100 Hz (the
# personality's own rate loop runs at 400 Hz whatever this says).
vehicle: quad_x
model: rigid_body
rate_hz: 100
duration_s: 40
reference_model:
  continuous_A: [[-8.0, 0.0, 0.0], [0.0, -8.0, 0.0], [0.0, 0.0, -4.0]]
reference:
  type: square
  amplitude_deg_s: [10, 10, 5]
  frequency_hz: [0.5, 0.4, 0.3]
effectiveness: [1, 1, 1, 1]
faults:
  - {time_s: 20.0, motor: 1, effectiveness: 0.75}
adaptation:
  enabled: true
  eta0: max
  R: 1.0
