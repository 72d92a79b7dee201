"""A pure-Python multirotor that speaks MAVLink like an autopilot.

- the plant models it flies live in :mod:`mixers.plants` (pure mathematics, shared
  with the companion's offline simulator)
- the MAVLink vehicle endpoint, parameters, faults, clocks and the ``sitl-stub`` CLI
"""
