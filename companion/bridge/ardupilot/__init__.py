"""The ArduPilot Lua bridge: the script (package data) and ``companion bridge ardupilot --install``."""
