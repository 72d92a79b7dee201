"""Plant models of the rate loop, selected by a scenario's ``model`` key.

Every plant has the same small interface (:class:`RatePlant`): it advances one
control period for a command ``u`` (squared rotor speeds, (rad/s)^2, as the
allocator produces them: about hover or absolute, :class:`mixers.actuation.SquaredSpeeds`)
under per-motor effectiveness Lambda, and reports the measured body rates, the
accelerometer's specific force along body z and the tilt where the model has them.
No clocks, no I/O.

The environment of a scenario (``simulation.environment`` and its keys, :mod:`mixers.plants.environment`)
acts on the rigid-body plants; the linear model (no rotors, no substeps, no attitude) ignores it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..actuation import SquaredSpeeds
from ..design import plant_matrices
from ..geometry import effectiveness_matrix
from .linear import LinearRatePlant
from .rigid_body import RigidBodyPlant

if TYPE_CHECKING:  # mixers.scenario imports this package's environment module
    from ..scenario import Scenario


class RatePlant(Protocol):
    @property
    def rates_rad_s(self) -> np.ndarray:
        """Measured body rates [p, q, r] (rad/s), shape (3,); a copy."""
        ...

    @property
    def measured_rates(self) -> tuple[float, ...]:
        """:attr:`rates_rad_s` as Python floats (rad/s), without building an array."""
        ...

    @property
    def specific_force_z_m_s2(self) -> float | None:
        """Measured specific force along body z (m/s^2; -T/m in hover), None if not modelled."""
        ...

    @property
    def tilt_rad(self) -> float | None:
        """Angle of the body z axis from vertical (rad), None if attitude is not modelled."""
        ...

    def step(self, u: np.ndarray, effectiveness: np.ndarray,
             speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER) -> None:
        """Advance one control period with command ``u`` (l,) and Lambda diagonal (l,)."""
        ...


def make_plant(scenario: Scenario) -> RatePlant:
    """The plant a scenario asks for (``linear`` or ``rigid_body``)."""
    if scenario.model == "linear":
        A, B = plant_matrices(scenario.frame.inertia_kg_m2, scenario.period_s)
        return LinearRatePlant(A=A, B=B, M=effectiveness_matrix(scenario.frame))
    return RigidBodyPlant.from_scenario(scenario)


__all__ = ["LinearRatePlant", "RatePlant", "RigidBodyPlant", "make_plant"]
