"""``companion bench``: speed figures of the allocator, the live loop and the simulators.

Modules: :mod:`.allocator` (in-process controller steps), :mod:`.latency` (round trips
over loopback UDP between separate processes), :mod:`.throughput` (simulated seconds per
wall second), :mod:`.peers` (the processes the latency and lockstep runs start:
the fake autopilot, the bare echo and the MAVSDK peers), :mod:`.ardupilot_side` (the fake
autopilot's ArduPilot personality: the Lua bridge's side of ``--output ardupilot-lua``),
:mod:`.runner` (the command).

Nothing here is imported by the service; this package stays light at import time
because ``python -m companion.bench.peers`` starts from it.
"""
