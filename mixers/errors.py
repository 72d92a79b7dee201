"""Error types raised by the allocation core.

Every error says what was expected and what was found, naming the field and the
value, so a user can fix the file or the call without reading the code.
"""


class ConfigError(ValueError):
    """A frame, scenario or design parameter has a missing, unknown or bad value."""


class DesignError(ValueError):
    """The control design is infeasible (rank, singularity, stability, learning rate)."""
