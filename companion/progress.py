"""When to feed the systemd watchdog: on progress, not on a timer.

The watchdog is fed only when, since the last feed, every rate sample that arrived from
the autopilot was dealt with (answered with a command, or refused and counted), or no
sample arrived at all (waiting for an autopilot, telemetry lost, link being re-opened:
nothing to answer). Samples arriving with nothing answered or refused means the control
path is stuck; and an event loop that is blocked never gets here. Either way systemd's
``WatchdogSec=`` runs out and ``Restart=on-failure`` restarts the service.
"""

from __future__ import annotations


class ProgressWatchdog:
    """Counts in, decision out (pure: the service sends the WATCHDOG=1)."""

    def __init__(self) -> None:
        self._arrived = 0
        self._handled = 0
        self.withheld = 0  # feeds withheld because samples went unanswered

    def should_feed(self, *, arrived: int, handled: int) -> bool:
        """``arrived``: samples from the autopilot so far; ``handled``: commands + refusals so far."""
        waiting = arrived == self._arrived
        progressed = handled > self._handled
        self._arrived, self._handled = arrived, handled
        if waiting or progressed:
            return True
        self.withheld += 1
        return False
