"""PX4 >= 1.15 personality of the SITL stub over uXRCE-DDS (growing; for now the test peer).

:mod:`sitl_stub.px4.peer` stands where PX4's XRCE agent would: it publishes ``fmu/out`` telemetry
and subscribes to ``fmu/in`` commands with PX4's topic names and QoS, knowing only one release's
message definitions (:mod:`ddsio.px4_msgs`).
"""
