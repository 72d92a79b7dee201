"""Rotor geometry -> effectiveness matrix M.

Sign convention (stated once, used everywhere)
----------------------------------------------
- Body frame FRD: x forward, y right, z down; rates x = [p, q, r] in rad/s
  (roll, pitch, yaw), moments in N m, positive by the right-hand rule about
  those axes.
- A rotor sits at ``position_m = (x, y, z)`` and pushes along -z with thrust
  ``k_l w^2`` (N, ``w`` its speed in rad/s). Its moment is ``r x F``:
  roll ``-y k_l w^2``, pitch ``+x k_l w^2``.
- ``azimuth_deg`` places a rotor at ``arm (cos a, sin a)``, measured from the
  nose towards the right wing (clockwise seen from above).
- ``spin`` is seen from above. The reaction torque of a rotor spinning
  counter-clockwise turns the body clockwise, i.e. positive yaw:
  yaw ``+k_d w^2`` for ``ccw``, ``-k_d w^2`` for ``cw`` (as PX4's KM > 0).
- Rotors are numbered 1..l in the order listed in the frame file; column i of
  M belongs to rotor i.

With these rules the paper's Table I hexacopter (rotors at azimuth 0, -60,
-120, 180, 120, 60 deg, spins cw/ccw alternating from rotor 1) gives eq. (21).

Frames are YAML files shipped in ``mixers/frames`` and looked up by name, or
any path to such a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .fields import Section, check_matrix, check_vector, load_yaml_mapping

GRAVITY_M_S2 = 9.80665

_SPINS = {"ccw": 1.0, "cw": -1.0}


@dataclass(frozen=True, kw_only=True, slots=True)
class Rotor:
    """One rotor: position (m, body FRD), spin (+1 ccw, -1 cw seen from above), coefficients."""

    position_m: tuple[float, float, float]
    spin: float
    thrust_coefficient: float  # k_l, N / (rad/s)^2
    drag_coefficient: float  # k_d, N m / (rad/s)^2


@dataclass(frozen=True, kw_only=True, slots=True)
class Frame:
    """A multirotor airframe.

    Attributes
    ----------
    inertia_kg_m2 : ndarray, shape (3, 3)
        Inertia tensor about the body axes.
    rotors : tuple of Rotor, length l
    mass_kg : float or None
        Needed for hover trim (rigid-body simulation, normalised commands).
    max_rotor_speed_rad_s : float
    motor_time_constant_s : float
        First-order motor lag.
    """

    name: str
    description: str
    inertia_kg_m2: np.ndarray
    rotors: tuple[Rotor, ...]
    mass_kg: float | None
    max_rotor_speed_rad_s: float
    motor_time_constant_s: float

    @property
    def motor_count(self) -> int:
        return len(self.rotors)


def cos_sin_deg(angle_deg: float) -> tuple[float, float]:
    """Cosine and sine of an angle in degrees, exact at multiples of 30 and 45 deg.

    Reducing by quadrant first makes symmetric rotors give exactly opposite
    columns of M, so structural identities (rows 4-6 of theta_hat = minus
    rows 1-3 for the paper's hexacopter) hold to the last bit.
    """
    a = math.fmod(angle_deg, 360.0)
    if a < 0.0:
        a += 360.0
    quadrant, rest = divmod(a, 90.0)
    exact = {0.0: (1.0, 0.0), 30.0: (math.sqrt(3.0) / 2.0, 0.5), 45.0: (math.sqrt(0.5), math.sqrt(0.5)),
             60.0: (0.5, math.sqrt(3.0) / 2.0)}
    if rest in exact:
        c, s = exact[rest]
    else:
        c, s = math.cos(math.radians(rest)), math.sin(math.radians(rest))
    for _ in range(int(quadrant)):
        c, s = -s, c  # rotate by +90 deg
    return c, s


def effectiveness_matrix(frame: Frame) -> np.ndarray:
    """Moment effectiveness M (n = 3 rows: roll, pitch, yaw; l columns: rotors).

    ``M @ u`` is the body moment in N m produced by squared rotor speeds ``u``
    in (rad/s)^2, eq. (1). See the module docstring for the sign convention.

    Returns
    -------
    ndarray, shape (3, l)
    """
    columns = []
    for rotor in frame.rotors:
        x, y, _ = rotor.position_m
        k_l = rotor.thrust_coefficient
        columns.append((-y * k_l, x * k_l, rotor.spin * rotor.drag_coefficient))
    return np.array(columns, dtype=float).T + 0.0  # + 0.0 turns -0.0 into 0.0 for printing


def thrust_vector(frame: Frame) -> np.ndarray:
    """Thrust (N, upwards) per squared rotor speed, shape (l,)."""
    return np.array([r.thrust_coefficient for r in frame.rotors], dtype=float)


def hover_speed_squared(frame: Frame) -> np.ndarray:
    """Squared rotor speeds (rad/s)^2 that hold the vehicle in hover, shape (l,).

    The least-norm solution of ``thrust . w2 = m g`` with zero moment
    (``M w2 = 0``); for a symmetric frame, ``w2_i = m g / sum(k_l)``.

    Raises
    ------
    ConfigError
        The frame has no mass, or hover needs a rotor beyond its maximum speed.
    """
    if frame.mass_kg is None:
        raise ConfigError(f"frame '{frame.name}': mass_kg is needed for hover trim but is not set")
    stacked = np.vstack([thrust_vector(frame), effectiveness_matrix(frame)])
    target = np.array([frame.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0])
    hover = np.linalg.pinv(stacked) @ target
    limit = frame.max_rotor_speed_rad_s**2
    if np.any(hover < 0.0) or np.any(hover > limit):
        raise ConfigError(
            f"frame '{frame.name}': hover needs squared rotor speeds {np.round(hover, 1).tolist()}, "
            f"outside [0, max_rotor_speed_rad_s^2 = {limit}]"
        )
    return hover


def shipped_frames() -> list[str]:
    """Names of the frames shipped with the package."""
    folder = resources.files("mixers") / "frames"
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_frame(name_or_path: str | Path) -> Frame:
    """Load a shipped frame by name (``"hex_x"``) or a frame file by path."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text or Path(text).exists():
        return frame_from_mapping(load_yaml_mapping(text, "frame"), where=f"frame '{text}'")
    resource = resources.files("mixers") / "frames" / f"{text}.yaml"
    if not resource.is_file():
        known = ", ".join(shipped_frames())
        raise ConfigError(f"frame '{text}': no such shipped frame (known: {known}) and no such file")
    with resources.as_file(resource) as path:
        return frame_from_mapping(load_yaml_mapping(path, "frame"), where=f"frame '{text}'")


def frame_from_mapping(mapping: dict, *, where: str = "frame") -> Frame:
    """Build and validate a :class:`Frame` from a parsed frame file."""
    s = Section(mapping, where)
    name = s.string("name")
    description = s.string("description", "")
    inertia = _inertia(s.raw("inertia_kg_m2"), f"{where}.inertia_kg_m2")
    mass = s.number("mass_kg", None, positive=True)
    arm = s.number("arm_length_m", None, positive=True)
    k_l = s.number("thrust_coefficient", positive=True)
    k_d = s.number("drag_coefficient", positive=True)
    max_speed = s.number("max_rotor_speed_rad_s", positive=True)
    tau = s.number("motor_time_constant_s", positive=True)
    rotor_items = s.sequence("rotors")
    s.finish()
    if not rotor_items:
        raise ConfigError(f"{where}.rotors: at least one rotor is needed")
    rotors = tuple(
        _rotor(item, f"{where}.rotors[{i}]", arm=arm, k_l=k_l, k_d=k_d) for i, item in enumerate(rotor_items)
    )
    frame = Frame(
        name=name,
        description=description,
        inertia_kg_m2=inertia,
        rotors=rotors,
        mass_kg=mass,
        max_rotor_speed_rad_s=max_speed,
        motor_time_constant_s=tau,
    )
    rank = np.linalg.matrix_rank(effectiveness_matrix(frame))
    if rank < 3:
        raise ConfigError(f"{where}: effectiveness matrix has rank {rank}, 3 is needed to control roll, pitch and yaw")
    return frame


def _inertia(value: object, name: str) -> np.ndarray:
    if isinstance(value, list) and value and not isinstance(value[0], list):
        inertia = np.diag(check_vector(value, name, length=3))
    else:
        inertia = check_matrix(value, name, shape=(3, 3))
    if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * np.abs(inertia).max()):
        raise ConfigError(f"{name}: inertia tensor must be symmetric, found {inertia.tolist()}")
    if np.linalg.eigvalsh(inertia).min() <= 0.0:
        raise ConfigError(f"{name}: inertia tensor must be positive definite, found {inertia.tolist()}")
    return inertia


def _rotor(item: object, where: str, *, arm: float | None, k_l: float, k_d: float) -> Rotor:
    s = Section(item, where)
    spin_name = s.string("spin", choices=tuple(_SPINS))
    if s.has("position_m"):
        position = s.vector("position_m")
        if len(position) not in (2, 3):
            raise ConfigError(f"{where}.position_m: expected [x, y] or [x, y, z], found {position.tolist()}")
        x, y, z = (*position, 0.0)[:3]
        if s.has("azimuth_deg"):
            raise ConfigError(f"{where}: give either position_m or azimuth_deg, not both")
    else:
        azimuth = s.number("azimuth_deg")
        length = s.number("arm_length_m", arm, positive=True)
        if length is None:
            raise ConfigError(f"{where}.arm_length_m: missing (set it on the rotor or on the frame)")
        c, sn = cos_sin_deg(azimuth)
        x, y, z = length * c, length * sn, 0.0
    rotor = Rotor(
        position_m=(float(x), float(y), float(z)),
        spin=_SPINS[spin_name],
        thrust_coefficient=s.number("thrust_coefficient", k_l, positive=True),
        drag_coefficient=s.number("drag_coefficient", k_d, positive=True),
    )
    s.finish()
    return rotor
