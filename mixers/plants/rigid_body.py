"""Nonlinear rotational dynamics of a multirotor: rigid body, rotor thrust and drag, motor lag.

Model (body frame FRD, see :mod:`mixers.geometry` for the sign convention)
--------------------------------------------------------------------------
State: body rates ``w`` (rad/s, shape (3,)), attitude quaternion ``q``
(scalar first, body -> NED, shape (4,)) and rotor speeds ``omega`` (rad/s,
shape (l,)).

- Rotors: rotor ``i`` pushes ``Lambda_i k_l omega_i^2`` (N) and its drag
  torque is ``Lambda_i k_d omega_i^2`` (N m), so the body moment is
  ``tau = M (Lambda * omega^2)`` with ``M = effectiveness_matrix(frame)``
  (N m / (rad/s)^2, shape (3, l)); using M itself keeps the plant and the
  allocator's model in agreement by construction.
- Motors: ``omega' = (omega_cmd - omega) / T_m`` with ``T_m =
  frame.motor_time_constant_s``; ``omega_cmd^2 = clip(w_h^2 + u, 0,
  omega_max^2)`` for the allocator's ``u`` (squared speeds about hover trim
  ``w_h^2``, as in :mod:`mixers.actuation`).
- Rigid body: ``I w' = tau - w x (I w)`` and ``q' = 0.5 q (x) [0, w]``.

Integration
-----------
``omega_cmd`` is held over a control period, so the motor equation is linear
with constant input and is solved in closed form:
``omega(t) = c + (omega_0 - c) exp(-t / T_m)``. That is exact, stays inside
``[0, omega_max]`` (a convex combination of two speeds that are) and is stable
for any ``T_m``, where RK4 would diverge once ``T_m`` < h / 2.8.

``(w, q)`` is integrated with fixed-step RK4 at the physics rate, ``q``
renormalised after each substep. RK4 samples the rotor moment at the start,
middle and end of a substep with weights 1/6, 4/6, 1/6. Start and end use the
exact moment; the middle value is set so that the weighted sum equals the
exact mean over the substep (``omega^2(t)`` is a sum of exponentials). For a
smooth moment that middle value differs from the midpoint sample by O(h^4), so
RK4 keeps its order; for a motor transient shorter than ``h`` the impulse stays
exact, where point samples would bias it by up to h/6.

Translational motion is not simulated; the total thrust is reported for
telemetry. The substep loop works on Python floats, not NumPy: for 3- and
4-vectors each NumPy call costs about a microsecond, a whole RK4 substep in
floats about 3.5 us (2.5 us for a diagonal inertia tensor, every shipped frame,
whose integrator leaves out the products by its zero entries).

Environment
-----------
Vibration, turbulence, a CG offset, the autopilot's gyro low-pass and sample jitter come from
:mod:`mixers.plants.environment` (docs/environment.md): the turbulence torque joins the rotor moment
at the RK4 stages, the CG offset the effectiveness, and the gyro sample is built from the body rates
at every substep end. A calm environment (the default) takes none of these paths: the plant's
numbers are those it had without one, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..actuation import SquaredSpeeds
from ..geometry import Frame, effectiveness_matrix, hover_speed_squared, thrust_vector
from .environment import Environment, EnvironmentSettings, NoiseStreams, cg_moment_matrix

if TYPE_CHECKING:  # mixers.scenario imports this package's environment module
    from ..scenario import Scenario


def _inertia_coefficients(inertia: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``I`` and ``I^-1`` (inertia in kg m^2, shape (3, 3)) as 9 Python floats each, row major."""
    return tuple(inertia.ravel().tolist()), tuple(np.linalg.inv(inertia).ravel().tolist())


def stage_basis(substeps: int, substep_s: float, motor_time_constant_s: float) -> np.ndarray:
    """Weights of ``[1, e, e^2]`` (``e = exp(-t / T_m)`` from the period start) at every RK4 stage.

    ``omega^2(t) = c^2 + 2 c (omega_0 - c) e + (omega_0 - c)^2 e^2``, so each stage moment is
    these weights times per-period coefficients. Rows (shape (2 n + 1, 3)): the substep
    boundaries (even rows) and the RK4 middle values (odd rows), chosen so that the weighted sum
    1/6, 4/6, 1/6 equals the exact mean over each substep (see the module docstring).
    """
    n, h, tm = substeps, substep_s, motor_time_constant_s
    e = np.exp(-np.arange(n + 1) * h / tm)
    boundary = np.column_stack([np.ones(n + 1), e, e * e])
    mean = boundary[:-1] * [1.0, -math.expm1(-h / tm) * tm / h, -math.expm1(-2.0 * h / tm) * tm / (2.0 * h)]
    middle = (6.0 * mean - boundary[:-1] - boundary[1:]) / 4.0
    basis = np.empty((2 * n + 1, 3))
    basis[0::2] = boundary
    basis[1::2] = middle
    return basis


class RigidBodyPlant:
    """Multirotor rate plant: nonlinear rigid body with rotor lag, effectiveness and a noisy gyro.

    Implements :class:`mixers.plants.RatePlant`. See the module docstring for the
    equations and the integration scheme.

    Parameters
    ----------
    frame : Frame
        Airframe; ``mass_kg`` must be set (hover trim).
    control_period_s : float
        Time one :meth:`step` advances (s).
    physics_rate_hz : float
        Internal RK4 rate; ``round(control_period_s * physics_rate_hz)`` (at least 1)
        substeps of equal length per control period.
    gyro_noise_rad_s : float
        Standard deviation of the white gyro noise per axis (rad/s).
    gyro_bias_rad_s : array_like, shape (3,)
        Constant gyro bias (rad/s).
    seed : int
        Seed of the gyro noise generator.
    accel_noise_m_s2 : float
        Standard deviation of the white accelerometer noise on ``f_z`` (m/s^2), drawn from
        its own generator (seeded from ``seed``) so the gyro noise does not change with it.
    initial_rates_rad_s : array_like, shape (3,), optional
        Initial body rates (rad/s), zero by default. The plant starts level at hover trim.
    environment : EnvironmentSettings, optional
        Vibration, turbulence, CG offset, gyro low-pass and sample jitter (calm by default); its
        random streams are seeded from ``seed`` (:func:`mixers.plants.environment.stream_generators`).

    Attributes
    ----------
    substeps : int
        RK4 substeps per control period, each ``substep_s`` long (s).
    inertia_kg_m2 : ndarray, shape (3, 3)
    hover_speed_squared : ndarray, shape (l,)
        Trim ``w_h^2`` ((rad/s)^2) that ``u`` is measured from.
    """

    def __init__(
        self,
        frame: Frame,
        *,
        control_period_s: float,
        physics_rate_hz: float = 1000.0,
        gyro_noise_rad_s: float = 0.0,
        gyro_bias_rad_s: ArrayLike = (0.0, 0.0, 0.0),
        seed: int = 0,
        accel_noise_m_s2: float = 0.0,
        initial_rates_rad_s: ArrayLike | None = None,
        environment: EnvironmentSettings | None = None,
    ) -> None:
        if not (math.isfinite(control_period_s) and control_period_s > 0.0):
            raise ValueError(f"control_period_s: must be a finite number > 0, found {control_period_s!r}")
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0.0):
            raise ValueError(f"physics_rate_hz: must be a finite number > 0, found {physics_rate_hz!r}")
        if not (math.isfinite(gyro_noise_rad_s) and gyro_noise_rad_s >= 0.0):
            raise ValueError(f"gyro_noise_rad_s: must be a finite number >= 0, found {gyro_noise_rad_s!r}")
        self.frame = frame
        self.control_period_s = float(control_period_s)
        self.substeps = max(1, round(control_period_s * physics_rate_hz))
        self.substep_s = self.control_period_s / self.substeps
        self.inertia_kg_m2 = np.array(frame.inertia_kg_m2, dtype=float)
        self.motor_count = frame.motor_count
        if not (math.isfinite(accel_noise_m_s2) and accel_noise_m_s2 >= 0.0):
            raise ValueError(f"accel_noise_m_s2: must be a finite number >= 0, found {accel_noise_m_s2!r}")
        if frame.mass_kg is None:
            raise ValueError(f"frame '{frame.name}': mass_kg is needed by the rigid-body plant")
        self.gyro_noise_rad_s = float(gyro_noise_rad_s)
        self.accel_noise_m_s2 = float(accel_noise_m_s2)
        self._mass_kg = float(frame.mass_kg)
        self.gyro_bias_rad_s = _vector3(gyro_bias_rad_s, "gyro_bias_rad_s")
        self.hover_speed_squared = hover_speed_squared(frame)
        self._max_speed = float(frame.max_rotor_speed_rad_s)
        self.max_speed_squared = self._max_speed**2

        # Rows: thrust (N), roll, pitch, yaw moment (N m), per squared rotor speed.
        self._wrench_matrix = np.vstack([thrust_vector(frame), _moment_matrix(frame, environment)])
        self._inertia, self._inverse_inertia = _inertia_coefficients(self.inertia_kg_m2)
        # Entries 1, 2, 3, 5, 6, 7 of the row-major 3 x 3: the off-diagonal ones, of I and of I^-1.
        self._diagonal_inertia = all(
            values[i] == 0.0 for values in (self._inertia, self._inverse_inertia) for i in (1, 2, 3, 5, 6, 7))
        self._moment_matrix_T = self._wrench_matrix[1:].T
        self._thrust_row = self._wrench_matrix[0]
        self._hover_list = self.hover_speed_squared.tolist()

        self._stage_basis = stage_basis(self.substeps, self.substep_s, frame.motor_time_constant_s)
        self._decay_per_period = math.exp(-self.control_period_s / frame.motor_time_constant_s)
        self._speed_terms = np.empty((3, self.motor_count))
        self._bias = tuple(self.gyro_bias_rad_s.tolist())

        w0 = np.zeros(3) if initial_rates_rad_s is None else _vector3(initial_rates_rad_s, "initial_rates_rad_s")
        self._w = tuple(w0.tolist())
        self._q = (1.0, 0.0, 0.0, 0.0)
        # Python floats, not arrays: the step works on them element by element.
        self._omega = np.sqrt(self.hover_speed_squared).tolist()
        self._effectiveness = [1.0] * self.motor_count
        self._rng = np.random.default_rng(seed)
        self._accel_rng = np.random.default_rng([seed, 1])
        self._environment = None if environment is None or not environment.senses else Environment(
            environment, frame, substeps=self.substeps, substep_s=self.substep_s, seeds=[seed],
            initial_rates_rad_s=w0[None])
        self._measured = self._measure(self._w)
        self._accel_noise = self._draw_accel_noise()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> RigidBodyPlant:
        """The plant for ``scenario``: its frame, control period and simulation settings."""
        sim = scenario.simulation
        return cls(
            scenario.frame,
            control_period_s=scenario.period_s,
            physics_rate_hz=sim.physics_rate_hz,
            gyro_noise_rad_s=sim.gyro_noise_rad_s,
            gyro_bias_rad_s=sim.gyro_bias_rad_s,
            seed=sim.seed,
            accel_noise_m_s2=sim.accel_noise_m_s2,
            environment=sim.environment,
        )

    @property
    def rates_rad_s(self) -> np.ndarray:
        """Measured rates ``w + bias + noise`` (rad/s), shape (3,); one noise sample per step. With an
        environment ``w`` is the gyro sample of :mod:`mixers.plants.environment` (vibration, low-pass, jitter)."""
        return np.array(self._measured)

    @property
    def measured_rates(self) -> tuple[float, float, float]:
        """:attr:`rates_rad_s` as three Python floats (rad/s), for callers that need no array."""
        return self._measured

    @property
    def specific_force_z_m_s2(self) -> float:
        """Measured specific force along body z (m/s^2): ``-T / m`` plus noise, one sample per step."""
        force = -self.thrust_N / self._mass_kg
        if self.accel_noise_m_s2 > 0.0:
            force += self._accel_noise
        return force

    @property
    def tilt_rad(self) -> float:
        """Angle between the body z axis and the vertical (rad): ``acos(R_zz)``."""
        _, b, c, _ = self._q
        return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (b * b + c * c))))

    @property
    def true_rates_rad_s(self) -> np.ndarray:
        """True body rates [p, q, r] (rad/s), shape (3,)."""
        return np.array(self._w)

    @property
    def attitude_quaternion(self) -> np.ndarray:
        """Attitude [qw, qx, qy, qz] (body -> NED, unit norm), shape (4,)."""
        return np.array(self._q)

    @property
    def euler_rad(self) -> np.ndarray:
        """[roll, pitch, yaw] (rad), ZYX (yaw-pitch-roll) angles of the attitude, shape (3,)."""
        return np.array(self.euler_angles)

    @property
    def euler_angles(self) -> tuple[float, float, float]:
        """:attr:`euler_rad` as three Python floats (rad), for callers that need no array."""
        a, b, c, d = self._q
        roll = math.atan2(2.0 * (a * b + c * d), 1.0 - 2.0 * (b * b + c * c))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (a * c - d * b))))
        yaw = math.atan2(2.0 * (a * d + b * c), 1.0 - 2.0 * (c * c + d * d))
        return roll, pitch, yaw

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        """Rotor speeds omega (rad/s), shape (l,), each in [0, max_rotor_speed_rad_s]."""
        return np.array(self._omega)

    @property
    def thrust_N(self) -> float:
        """Total thrust ``sum(Lambda k_l omega^2)`` (N, upwards) at the current rotor speeds."""
        return float(self._thrust_row @ (np.array(self._effectiveness) * np.array(self._omega) ** 2))

    def rotation_matrix(self) -> np.ndarray:
        """R(q), shape (3, 3): maps body (FRD) vectors to NED."""
        a, b, c, d = self._q
        return np.array([
            [1.0 - 2.0 * (c * c + d * d), 2.0 * (b * c - a * d), 2.0 * (b * d + a * c)],
            [2.0 * (b * c + a * d), 1.0 - 2.0 * (b * b + d * d), 2.0 * (c * d - a * b)],
            [2.0 * (b * d - a * c), 2.0 * (c * d + a * b), 1.0 - 2.0 * (b * b + c * c)],
        ])

    def angular_momentum_body(self) -> np.ndarray:
        """``I w`` (kg m^2 / s, body axes), shape (3,)."""
        return self.inertia_kg_m2 @ np.array(self._w)

    def angular_momentum_world(self) -> np.ndarray:
        """``R(q) I w`` (kg m^2 / s, NED axes), shape (3,); constant without external moment."""
        return self.rotation_matrix() @ self.angular_momentum_body()

    def step(self, u: np.ndarray, effectiveness: np.ndarray,
             speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER) -> None:
        """Advance one control period.

        Parameters
        ----------
        u : ndarray, shape (l,)
            Squared rotor speeds ((rad/s)^2) about hover trim or absolute (``speeds``); the
            command is clipped to ``[0, omega_max^2]`` (after adding trim), NaN stops the rotor.
        effectiveness : ndarray, shape (l,)
            Lambda diagonal, scaling each rotor's thrust and drag torque (0: rotor lost).
        speeds : SquaredSpeeds
            What ``u`` is measured from.
        """
        u = np.asarray(u, dtype=float)
        lam = np.asarray(effectiveness, dtype=float)
        if u.shape != (self.motor_count,) or lam.shape != (self.motor_count,):
            raise ValueError(
                f"u and effectiveness: expected shape ({self.motor_count},), found {u.shape} and {lam.shape}"
            )
        # fmax/fmin semantics, not clip: NaN maps to 0, a garbage command stops the rotor.
        # Element by element on Python floats: the same IEEE operations as the NumPy ufuncs,
        # so the same bits, at a fraction of the per-call cost on l-vectors.
        absolute = u.tolist()
        if speeds is not SquaredSpeeds.ABSOLUTE:
            absolute = [trim + value for trim, value in zip(self._hover_list, absolute, strict=True)]
        lam_values = lam.tolist()
        max_sq, max_speed, decay = self.max_speed_squared, self._max_speed, self._decay_per_period
        square_terms, cross_terms, gap_terms, omega = [], [], [], []
        sqrt = math.sqrt
        # Conditional expressions, not min/max: a builtin call costs more than the comparison.
        for wanted_sq, speed, weight in zip(absolute, self._omega, lam_values, strict=True):
            cmd_sq = (wanted_sq if wanted_sq < max_sq else max_sq) if wanted_sq > 0.0 else 0.0
            cmd = sqrt(cmd_sq)
            gap = speed - cmd
            square_terms.append(cmd_sq * weight)  # not cmd**2: steady state reproduces the command exactly
            cross_terms.append(cmd * gap * 2.0 * weight)
            gap_terms.append(gap * gap * weight)
            # Clamp only the rounding of a convex combination of two speeds in [0, omega_max].
            new_speed = cmd + gap * decay
            omega.append((new_speed if new_speed < max_speed else max_speed) if new_speed > 0.0 else 0.0)
        terms = self._speed_terms
        terms[0] = square_terms
        terms[1] = cross_terms
        terms[2] = gap_terms
        # Stage moments (N m), shape (2 substeps + 1, 3): boundary, middle, boundary, ...
        # ndarray.dot: np.matmul's BLAS call (the same bits) without the ufunc overhead.
        moments = self._stage_basis.dot(terms.dot(self._moment_matrix_T))
        environment = self._environment
        boundaries: list[tuple[float, float, float]] | None = None
        if environment is not None:
            torques = environment.stage_torques()
            if torques is not None:
                moments += torques[0]
            boundaries = []
        if self._diagonal_inertia:
            self._integrate_diagonal(moments.tolist(), boundaries)
        else:
            self._integrate(moments.tolist(), boundaries)
        if environment is None:
            self._measured = self._measure(self._w)
        else:
            # The clamp above as ufuncs (the same bits), for the rotor angles of the vibration.
            command = np.sqrt(np.fmin(np.fmax(absolute, 0.0), max_sq))
            sample = environment.measure(np.array(boundaries)[None], np.array(self._omega)[None], command[None])
            self._measured = self._measure(tuple(sample[0].tolist()))
        self._omega = omega
        self._effectiveness = lam_values
        self._accel_noise = self._draw_accel_noise()

    def _integrate(self, moments: list[list[float]], boundaries: list[tuple[float, float, float]] | None) -> None:
        """RK4 over ``(w, q)``; ``moments`` (N m) alternates substep boundaries and middles; the rates at
        each substep's end are appended to ``boundaries`` unless it is None.

        Each stage evaluates ``w' = I^-1 (tau - w x I w)`` and ``q' = 0.5 q (x) [0, w]``
        (``q = a + b i + c j + d k``), written out in place: a function call per stage costs
        as much as the arithmetic. Locals: ``p, q, r`` are the body rates, ``a, b, c, d`` the
        quaternion, ``P .. D`` a stage's state, ``p1 .. d4`` the stage derivatives.
        """
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self._inertia
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._inverse_inertia
        h = self.substep_s
        half, sixth = 0.5 * h, h / 6.0
        p, q, r = self._w
        a, b, c, d = self._q
        for k in range(self.substeps):
            (sx, sy, sz), (mx_, my_, mz_), (ex, ey, ez) = moments[2 * k: 2 * k + 3]
            hx = i00 * p + i01 * q + i02 * r
            hy = i10 * p + i11 * q + i12 * r
            hz = i20 * p + i21 * q + i22 * r
            mx = sx - (q * hz - r * hy)
            my = sy - (r * hx - p * hz)
            mz = sz - (p * hy - q * hx)
            x, y, z = 0.5 * p, 0.5 * q, 0.5 * r
            p1 = j00 * mx + j01 * my + j02 * mz
            q1 = j10 * mx + j11 * my + j12 * mz
            r1 = j20 * mx + j21 * my + j22 * mz
            a1 = -b * x - c * y - d * z
            b1 = a * x + c * z - d * y
            c1 = a * y - b * z + d * x
            d1 = a * z + b * y - c * x
            P = p + half * p1
            Q = q + half * q1
            R = r + half * r1
            A = a + half * a1
            B = b + half * b1
            C = c + half * c1
            D = d + half * d1
            hx = i00 * P + i01 * Q + i02 * R
            hy = i10 * P + i11 * Q + i12 * R
            hz = i20 * P + i21 * Q + i22 * R
            mx = mx_ - (Q * hz - R * hy)
            my = my_ - (R * hx - P * hz)
            mz = mz_ - (P * hy - Q * hx)
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p2 = j00 * mx + j01 * my + j02 * mz
            q2 = j10 * mx + j11 * my + j12 * mz
            r2 = j20 * mx + j21 * my + j22 * mz
            a2 = -B * x - C * y - D * z
            b2 = A * x + C * z - D * y
            c2 = A * y - B * z + D * x
            d2 = A * z + B * y - C * x
            P = p + half * p2
            Q = q + half * q2
            R = r + half * r2
            A = a + half * a2
            B = b + half * b2
            C = c + half * c2
            D = d + half * d2
            hx = i00 * P + i01 * Q + i02 * R
            hy = i10 * P + i11 * Q + i12 * R
            hz = i20 * P + i21 * Q + i22 * R
            mx = mx_ - (Q * hz - R * hy)
            my = my_ - (R * hx - P * hz)
            mz = mz_ - (P * hy - Q * hx)
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p3 = j00 * mx + j01 * my + j02 * mz
            q3 = j10 * mx + j11 * my + j12 * mz
            r3 = j20 * mx + j21 * my + j22 * mz
            a3 = -B * x - C * y - D * z
            b3 = A * x + C * z - D * y
            c3 = A * y - B * z + D * x
            d3 = A * z + B * y - C * x
            P = p + h * p3
            Q = q + h * q3
            R = r + h * r3
            A = a + h * a3
            B = b + h * b3
            C = c + h * c3
            D = d + h * d3
            hx = i00 * P + i01 * Q + i02 * R
            hy = i10 * P + i11 * Q + i12 * R
            hz = i20 * P + i21 * Q + i22 * R
            mx = ex - (Q * hz - R * hy)
            my = ey - (R * hx - P * hz)
            mz = ez - (P * hy - Q * hx)
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p4 = j00 * mx + j01 * my + j02 * mz
            q4 = j10 * mx + j11 * my + j12 * mz
            r4 = j20 * mx + j21 * my + j22 * mz
            a4 = -B * x - C * y - D * z
            b4 = A * x + C * z - D * y
            c4 = A * y - B * z + D * x
            d4 = A * z + B * y - C * x
            p += sixth * (p1 + 2.0 * (p2 + p3) + p4)
            q += sixth * (q1 + 2.0 * (q2 + q3) + q4)
            r += sixth * (r1 + 2.0 * (r2 + r3) + r4)
            a += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            b += sixth * (b1 + 2.0 * (b2 + b3) + b4)
            c += sixth * (c1 + 2.0 * (c2 + c3) + c4)
            d += sixth * (d1 + 2.0 * (d2 + d3) + d4)
            norm = 1.0 / math.sqrt(a * a + b * b + c * c + d * d)
            a *= norm
            b *= norm
            c *= norm
            d *= norm
            if boundaries is not None:
                boundaries.append((p, q, r))
        self._w = (p, q, r)
        self._q = (a, b, c, d)

    def _integrate_diagonal(self, moments: list[list[float]],
                            boundaries: list[tuple[float, float, float]] | None) -> None:
        """:meth:`_integrate` for a diagonal inertia (every shipped frame), without the products
        by its zero entries: the same operations on the non-zero terms, so the same numbers.
        Only the sign of an exact zero can differ (``x + 0.0`` is ``+0.0`` for ``x = -0.0``),
        which compares equal and changes no non-zero result. About a fifth of a step's time."""
        i0, i1, i2 = self._inertia[0], self._inertia[4], self._inertia[8]
        j0, j1, j2 = self._inverse_inertia[0], self._inverse_inertia[4], self._inverse_inertia[8]
        h = self.substep_s
        half, sixth = 0.5 * h, h / 6.0
        p, q, r = self._w
        a, b, c, d = self._q
        for k in range(self.substeps):
            (sx, sy, sz), (mx_, my_, mz_), (ex, ey, ez) = moments[2 * k: 2 * k + 3]
            hx, hy, hz = i0 * p, i1 * q, i2 * r
            x, y, z = 0.5 * p, 0.5 * q, 0.5 * r
            p1 = j0 * (sx - (q * hz - r * hy))
            q1 = j1 * (sy - (r * hx - p * hz))
            r1 = j2 * (sz - (p * hy - q * hx))
            a1 = -b * x - c * y - d * z
            b1 = a * x + c * z - d * y
            c1 = a * y - b * z + d * x
            d1 = a * z + b * y - c * x
            P = p + half * p1
            Q = q + half * q1
            R = r + half * r1
            A = a + half * a1
            B = b + half * b1
            C = c + half * c1
            D = d + half * d1
            hx, hy, hz = i0 * P, i1 * Q, i2 * R
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p2 = j0 * (mx_ - (Q * hz - R * hy))
            q2 = j1 * (my_ - (R * hx - P * hz))
            r2 = j2 * (mz_ - (P * hy - Q * hx))
            a2 = -B * x - C * y - D * z
            b2 = A * x + C * z - D * y
            c2 = A * y - B * z + D * x
            d2 = A * z + B * y - C * x
            P = p + half * p2
            Q = q + half * q2
            R = r + half * r2
            A = a + half * a2
            B = b + half * b2
            C = c + half * c2
            D = d + half * d2
            hx, hy, hz = i0 * P, i1 * Q, i2 * R
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p3 = j0 * (mx_ - (Q * hz - R * hy))
            q3 = j1 * (my_ - (R * hx - P * hz))
            r3 = j2 * (mz_ - (P * hy - Q * hx))
            a3 = -B * x - C * y - D * z
            b3 = A * x + C * z - D * y
            c3 = A * y - B * z + D * x
            d3 = A * z + B * y - C * x
            P = p + h * p3
            Q = q + h * q3
            R = r + h * r3
            A = a + h * a3
            B = b + h * b3
            C = c + h * c3
            D = d + h * d3
            hx, hy, hz = i0 * P, i1 * Q, i2 * R
            x, y, z = 0.5 * P, 0.5 * Q, 0.5 * R
            p4 = j0 * (ex - (Q * hz - R * hy))
            q4 = j1 * (ey - (R * hx - P * hz))
            r4 = j2 * (ez - (P * hy - Q * hx))
            a4 = -B * x - C * y - D * z
            b4 = A * x + C * z - D * y
            c4 = A * y - B * z + D * x
            d4 = A * z + B * y - C * x
            p += sixth * (p1 + 2.0 * (p2 + p3) + p4)
            q += sixth * (q1 + 2.0 * (q2 + q3) + q4)
            r += sixth * (r1 + 2.0 * (r2 + r3) + r4)
            a += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            b += sixth * (b1 + 2.0 * (b2 + b3) + b4)
            c += sixth * (c1 + 2.0 * (c2 + c3) + c4)
            d += sixth * (d1 + 2.0 * (d2 + d3) + d4)
            norm = 1.0 / math.sqrt(a * a + b * b + c * c + d * d)
            a *= norm
            b *= norm
            c *= norm
            d *= norm
            if boundaries is not None:
                boundaries.append((p, q, r))
        self._w = (p, q, r)
        self._q = (a, b, c, d)

    def _draw_accel_noise(self) -> float:
        """This step's accelerometer noise on ``f_z`` (m/s^2); drawn every step, read or not."""
        if self.accel_noise_m_s2 > 0.0:
            return self.accel_noise_m_s2 * float(self._accel_rng.standard_normal())
        return 0.0

    def _measure(self, rates: tuple[float, float, float]) -> tuple[float, float, float]:
        """``rates`` (the body's, or the environment's gyro sample) plus bias and white noise (rad/s)."""
        (p, q, r), (bp, bq, br) = rates, self._bias
        p, q, r = p + bp, q + bq, r + br
        if self.gyro_noise_rad_s > 0.0:
            sigma = self.gyro_noise_rad_s
            np_, nq, nr = self._rng.standard_normal(3).tolist()
            p, q, r = p + sigma * np_, q + sigma * nq, r + sigma * nr
        return p, q, r


def _moment_matrix(frame: Frame, environment: EnvironmentSettings | None) -> np.ndarray:
    """M (3, l), N m per squared rotor speed, about the centre of gravity (an offset one adds its thrust moment)."""
    M = effectiveness_matrix(frame)
    if environment is None or not np.any(environment.cg_offset_m):
        return M
    return M + cg_moment_matrix(environment.cg_offset_m, thrust_vector(frame))


def _vector3(value: ArrayLike, name: str) -> np.ndarray:
    vector = np.array(value, dtype=float)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name}: expected 3 finite numbers, found {value!r}")
    return vector


class BatchRigidBodyPlant:
    """:class:`mixers.plants.rigid_body.RigidBodyPlant` for C members (same equations,
    same closed-form motor lag and moment-averaged RK4, same operation order).

    State ``Y`` has shape (7, C): body rates p, q, r (rad/s) and the quaternion a, b, c, d.
    """

    def __init__(self, scenario: Scenario, seeds: Sequence[int]) -> None:
        frame, sim = scenario.frame, scenario.simulation
        if frame.mass_kg is None:
            raise ValueError(f"frame '{frame.name}': mass_kg is needed by the rigid-body plant")
        self._mass_kg = float(frame.mass_kg)
        self._thrust_vector = thrust_vector(frame)
        count = len(seeds)
        self.count = count
        self.substeps = max(1, round(scenario.period_s * sim.physics_rate_hz))
        self.substep_s = scenario.period_s / self.substeps
        self.hover_speed_squared = hover_speed_squared(frame)
        self._max_speed = float(frame.max_rotor_speed_rad_s)
        self.max_speed_squared = self._max_speed**2
        self._moment_matrix_T = _moment_matrix(frame, sim.environment).T.copy()
        inertia = np.array(frame.inertia_kg_m2, dtype=float)
        self._inertia = inertia.tolist()
        self._inverse = np.linalg.inv(inertia).tolist()
        self._stage_basis = stage_basis(self.substeps, self.substep_s, frame.motor_time_constant_s)
        self._decay_per_period = math.exp(-scenario.period_s / frame.motor_time_constant_s)
        self.state = np.zeros((7, count))
        self.state[3] = 1.0
        self.omega = np.tile(np.sqrt(self.hover_speed_squared), (count, 1))
        self._bias = sim.gyro_bias_rad_s
        self._noise_std = float(sim.gyro_noise_rad_s)
        self._gyro_noise = NoiseStreams([np.random.default_rng(seed) for seed in seeds], 3)
        self._accel_noise_std = float(sim.accel_noise_m_s2)
        self._accel_noise = NoiseStreams([np.random.default_rng([seed, 1]) for seed in seeds], 1)
        self._environment = None if not sim.environment.senses else Environment(
            sim.environment, frame, substeps=self.substeps, substep_s=self.substep_s, seeds=seeds,
            initial_rates_rad_s=self.state[:3].T)
        self.effectiveness = np.ones((count, frame.motor_count))
        self.rates_rad_s = self._measure(self.state[:3].T)
        self.specific_force_z_m_s2 = self._measure_specific_force()

    def _measure(self, rates: np.ndarray) -> np.ndarray:
        """``rates`` (C, 3) (the bodies', or the environment's gyro samples) plus bias and white noise."""
        measured = rates + self._bias
        if self._noise_std > 0.0:
            measured += self._noise_std * self._gyro_noise.draw()
        return measured

    def _measure_specific_force(self) -> np.ndarray:
        """``-T / m`` plus accelerometer noise (m/s^2), shape (C,); T = sum(Lambda k omega^2)."""
        thrust_N = (self.effectiveness * self.omega**2) @ self._thrust_vector
        force = -thrust_N / self._mass_kg
        if self._accel_noise_std > 0.0:
            force += self._accel_noise_std * self._accel_noise.draw()[:, 0]
        return force

    def step(self, u: np.ndarray, effectiveness: np.ndarray, speeds: SquaredSpeeds) -> None:
        """Advance one control period; ``u`` (squared speeds measured as ``speeds`` says) and
        ``effectiveness`` of shape (C, l)."""
        absolute = u if speeds is SquaredSpeeds.ABSOLUTE else self.hover_speed_squared + u
        cmd_sq = np.fmin(np.fmax(absolute, 0.0), self.max_speed_squared)
        cmd = np.sqrt(cmd_sq)
        gap = self.omega - cmd
        terms = np.empty((self.count, 3, cmd.shape[1]))
        terms[:, 0] = cmd_sq
        np.multiply(cmd, gap, out=terms[:, 1])
        terms[:, 1] *= 2.0
        np.multiply(gap, gap, out=terms[:, 2])
        terms *= effectiveness[:, None, :]
        stage_moments = self._stage_basis @ (terms @ self._moment_matrix_T)  # (C, 2 substeps + 1, 3)
        environment = self._environment
        boundaries: list[np.ndarray] | None = None
        if environment is not None:
            torques = environment.stage_torques()
            if torques is not None:
                stage_moments += torques
            boundaries = []
        # (C, 2 substeps + 1, 3) -> (2 substeps + 1, 3, C)
        self._integrate(np.ascontiguousarray(stage_moments.transpose(1, 2, 0)), boundaries)
        if environment is None or boundaries is None:
            rates = self.state[:3].T
        else:  # (substeps, 3, C) -> (C, substeps, 3)
            rates = environment.measure(np.array(boundaries).transpose(2, 0, 1), self.omega, cmd)
        self.omega = np.minimum(np.maximum(cmd + gap * self._decay_per_period, 0.0), self._max_speed)
        self.effectiveness = effectiveness
        self.rates_rad_s = self._measure(rates)
        self.specific_force_z_m_s2 = self._measure_specific_force()

    def _derivative(self, y: np.ndarray, moment: np.ndarray) -> np.ndarray:
        """``(w', q')``, shape (7, C), for state ``y`` (7, C) and moment (3, C); terms with a
        zero inertia coefficient are left out, which changes no value."""
        p, q, r, a, b, c, d = y
        w = (p, q, r)
        hx, hy, hz = (_dot(row, w) for row in self._inertia)
        m = (moment[0] - (q * hz - r * hy), moment[1] - (r * hx - p * hz), moment[2] - (p * hy - q * hx))
        x, yy, z = 0.5 * p, 0.5 * q, 0.5 * r
        out = np.empty_like(y)
        for i, row in enumerate(self._inverse):
            out[i] = _dot(row, m)
        out[3] = -b * x - c * yy - d * z
        out[4] = a * x + c * z - d * yy
        out[5] = a * yy - b * z + d * x
        out[6] = a * z + b * yy - c * x
        return out

    def _integrate(self, moments: np.ndarray, boundaries: list[np.ndarray] | None) -> None:
        """RK4 over the state (7, C) with the stage moments (2 substeps + 1, 3, C); the rates (3, C) at
        each substep's end are appended to ``boundaries`` unless it is None."""
        f = self._derivative
        h = self.substep_s
        half, sixth = 0.5 * h, h / 6.0
        y = self.state
        for k in range(self.substeps):
            start, middle, end = moments[2 * k], moments[2 * k + 1], moments[2 * k + 2]
            k1 = f(y, start)
            k2 = f(y + half * k1, middle)
            k3 = f(y + half * k2, middle)
            k4 = f(y + h * k3, end)
            k2 += k3
            k2 *= 2.0
            k1 += k2
            k1 += k4
            k1 *= sixth
            y = y + k1
            quaternion = y[3:]
            norm = 1.0 / np.sqrt(quaternion[0] * quaternion[0] + quaternion[1] * quaternion[1]
                                 + quaternion[2] * quaternion[2] + quaternion[3] * quaternion[3])
            quaternion *= norm
            if boundaries is not None:
                boundaries.append(y[:3].copy())
        self.state = y


def _dot(row: Sequence[float], values: Sequence[np.ndarray]) -> np.ndarray:
    """``row . values`` summed left to right, skipping zero coefficients (``v + 0 * w == v``)."""
    total: np.ndarray | None = None
    for coefficient, value in zip(row, values, strict=True):
        if coefficient == 0.0:
            continue
        term = coefficient * value
        total = term if total is None else total + term
    return np.zeros_like(values[0]) if total is None else total
