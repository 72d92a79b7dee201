# Companion behind a MAVLink router (MAVProxy or mavlink-router) that also serves a
# ground station. The router forwards the autopilot's traffic to UDP 14541, e.g.
#
#   mavproxy.py --master=udpin:0.0.0.0:14550 --out=udpout:127.0.0.1:14541 --daemon
#   mavlink-routerd -e 127.0.0.1:14541 /dev/ttyAMA0:921600
#
# (docker-compose.yml's `router` profile runs the first one, with the stub as autopilot.)
# A router injects other systems' traffic (MAVProxy's own HEARTBEAT is system 255, a
# ground station's too), so the autopilot is named explicitly instead of "first seen".
scenario: paper                    # installed scenario name, or a path relative to this file
connect: udpin://0.0.0.0:14541     # 14540 stays free for a direct link
output: px4-actuator-control     # px4-actuator-control (#139: PX4 <= 1.13, the stub) | ardupilot-lua | px4-dds
component_id: 191                  # MAV_COMP_ID_ONBOARD_COMPUTER
system_id: null
autopilot:
  system_id: 1                     # the autopilot's MAV_SYS_ID (SYSID_THISMAV on ArduPilot)
  component_id: 1
telemetry: attitude
sample_rate_hz: null               # known stream rate (rate_hz must equal it); null: measured
reference_source: scenario
max_command_rate_deg_s: 30
actuator_group: 0
operators: []                       # senders whose SET_ATTITUDE_TARGET counts: [{system_id: 255, component_id: 190}]
px4_dds:                           # read by output px4-dds only (PX4 1.15+ over uXRCE-DDS)
  domain_id: 0                     # PX4's UXRCE_DDS_DOM_ID
  namespace: null                  # PX4's uxrce_dds_client -n; null: none
  release: "1.16"                  # "1.15" | "1.16" | "1.17" | "1.18": the message layouts
  rates_topic: vehicle_odometry    # or vehicle_angular_velocity (a custom export, up to 400 Hz)
  engage: false                    # true: request offboard and arm once the heartbeat ran 1 s
  record: null                     # DDS record of every sample in and out (companion replay)
safety:
  stale_after_periods: 5
  max_plausible_rate_deg_s: 2000
  theta_bound: null
  prediction_margin: 2              # x the frame's one-step limit on |x - (A x + B M u)|
  prediction_floor_deg_s: 3         # least gyro-noise allowance on every axis (the measured one when larger)
  resume_after_s: 1                 # clean telemetry before adaptation resumes after a fall-back
  rate_mismatch: redesign           # measured rate off rate_hz by > 10 %: redesign | refuse
  frozen_after_s: 0.25              # repeated rates while the model predicts motion: sensor frozen
health_rate_hz: 2
checkpoint:
  path: null
  interval_s: 10
tlog: null
health_file: /tmp/companion.health
log_level: INFO
reconnect: true                    # re-open a lost tcp/serial link; false: exit 1
signing: null                      # MAVLink 2 signing: {key_file: /etc/companion/mavlink.key, require: true}
