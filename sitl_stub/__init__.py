"""A pure-Python multirotor that speaks MAVLink like an autopilot.

- :mod:`sitl_stub.dynamics` plant models (pure: state -> next state), shared with the
  companion's offline simulator
- the MAVLink vehicle endpoint, parameters, faults, clocks and the ``sitl-stub`` CLI
"""
