# The ArduPilot bridge scenario (companion demo --autopilot ardupilot): hex_x flown by an
# ArduPilot-like 400 Hz rate controller, the bridge script sampling at 100 Hz (rate_hz is the
# sample rate the companion sees), a square-wave rate command well inside the vehicle's
# authority and motor 3 losing 40 % of its effectiveness half way through.
vehicle: hex_x
model: rigid_body
rate_hz: 100
duration_s: 40
reference_model:          # ardupilot-lua uses it only for the normaliser's P (1 + e^T P e)
  continuous_A: [[-5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, -5.0]]
reference:
  type: square
  amplitude_deg_s: [20, 20, 10]
  frequency_hz: [0.25, 0.25, 0.25]
faults:
  - {time_s: 20.0, motor: 3, effectiveness: 0.6}
adaptation:
  enabled: true
  eta0: max               # ardupilot-lua: just under its bound (19) in normalised units
  R: 1.0
