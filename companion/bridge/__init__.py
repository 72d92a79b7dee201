"""Autopilot bridges shipped with the companion (scripts that run on the autopilot)."""
