"""ArduPilot personality of the SITL stub (``sitl-stub --autopilot ardupilot``)."""
