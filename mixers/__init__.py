"""Allocation core: rotor geometry, allocators and design tools.

Pure mathematics over numpy arrays: nothing here opens a socket, reads a clock
or starts an event loop. Layout (after PX4's control allocation):

- :mod:`mixers.geometry`   frame description -> effectiveness matrix M (n x l)
- :mod:`mixers.allocation` allocators behind one small interface
- :mod:`mixers.design`     reference model, gains, Lyapunov P, learning-rate bound
- :mod:`mixers.controller` the rate controller (eqs. (4), (8)-(10)) that both the
  offline simulator and the live service run
- :mod:`mixers.plants`     plant models of the rate loop (linear (20), rigid body)
- :mod:`mixers.actuation`  normalised motor command <-> squared rotor speed
- :mod:`mixers.estimation` per-motor effectiveness implied by theta_hat
- :mod:`mixers.references` reference commands r(t): constant, sine, square
- :mod:`mixers.scenario`   typed scenario files (vehicle, reference, faults, adaptation)
- :mod:`mixers.fields`     typed YAML reading with errors that name the key

The only files read here are frame and scenario YAML, at start-up.
"""
