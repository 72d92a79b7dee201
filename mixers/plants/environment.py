"""What a real vehicle adds to the rigid body: vibration, turbulence, a CG offset, the autopilot's gyro
low-pass and sample jitter (docs/environment.md gives the physics, the parameters and the calibration).

One implementation for every plant: arrays carry a leading member axis C (1 for one vehicle, C for
:class:`mixers.plants.rigid_body.BatchRigidBodyPlant`), every random number comes from a member's own
seeded :class:`numpy.random.Generator` (no global state), so a batch member equals the single run.

Per control period of n RK4 substeps of h seconds (boundaries ``t_j = j h``, j = 0..n):

- **Turbulence** (:class:`Turbulence`): a torque per body axis (N m), an Ornstein-Uhlenbeck process
  with standard deviation ``sigma`` and correlation time ``T``, sampled exactly at the boundaries,
  ``tau_{j+1} = rho tau_j + sigma sqrt(1 - rho^2) xi_j`` with ``rho = exp(-h / T)``, linear in between;
  it enters the integrator with the rotor moment, so it moves the body.
- **CG offset** (:func:`cg_moment_matrix`): the thrust acts at the geometric centre, ``-c`` from the
  centre of gravity ``c`` (m, body FRD), so its moment is ``(-c) x (0, 0, -T) = (c_y T, -c_x T, 0)``:
  a constant moment at hover, linear in the rotors' squared speeds like the rotor moments themselves.
- **Vibration** (:class:`RotorVibration`): rotor i at rotation angle ``phi_i`` (``phi_i' = omega_i``)
  adds ``(omega_i / omega_h,i)^2 A_k,a cos(k phi_i + theta_k,i,a)`` to gyro axis a, for the rotor
  harmonic k = 1 (imbalance) and the blade-pass harmonic k = blades. The imbalance force grows with the
  square of the speed; ``A`` is the amplitude at the hover speed ``omega_h``; the phases ``theta``
  (the frame's structural transfer, unknown) and the initial angles are drawn once per member.
- **Raw gyro noise**: white, density ``rho`` (rad/s/sqrt(Hz)), ``rho sqrt(1 / (2 h))`` per boundary.
- **Gyro low-pass** (:class:`GyroLowPass`): a 2nd-order Butterworth (PX4's ``LowPassFilter2p``:
  bilinear transform, pre-warped to the cutoff) on the raw gyro ``w + vibration + noise`` at every boundary,
  i.e. at the physics rate, as PX4's ``IMU_GYRO_CUTOFF`` runs at the raw gyro rate.
- **Sample jitter** (:class:`SampleJitter`): the control sample is the filtered gyro at
  ``t_n - delta``, ``delta ~ U[0, jitter)``, interpolated linearly between boundaries.

The white noise per control sample (``gyro_noise_rad_s``), the bias and the accelerometer stay where they
were (the plants add them to this sample), so a calm environment leaves a plant's numbers untouched.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..filters import prewarped_butterworth2
from ..geometry import Frame, hover_speed_squared

#: Named environments a scenario's ``simulation.environment`` selects (docs/environment.md).
PROFILES = ("calm", "outdoor_hover")

#: Steps of noise a :class:`NoiseStreams` draws per generator call (memory: C x block x width floats).
NOISE_BLOCK_STEPS = 256

AXES = 3


def _zeros() -> np.ndarray:
    return np.zeros(AXES)


@dataclass(frozen=True, kw_only=True, slots=True)
class EnvironmentSettings:
    """The environment of a plant, in SI units; the defaults are all off (``calm``).

    Attributes
    ----------
    gyro_noise_density_rad_s_rthz : float
        White noise of the raw gyro per axis, one-sided density (rad/s/sqrt(Hz)): standard deviation
        ``density sqrt(f / 2)`` per physics sample at rate f, ahead of the low-pass like the vibration.
    vibration_rotor_rad_s : ndarray, shape (3,)
        Gyro vibration per rotor at its rotation frequency, amplitude at hover speed per body axis (rad/s).
    vibration_blade_pass_rad_s : ndarray, shape (3,)
        The same at the blade-pass frequency, ``blade_count`` times the rotation frequency (rad/s).
    blade_count : int
        Blades per propeller.
    turbulence_torque_Nm : ndarray, shape (3,)
        Standard deviation of the turbulence torque per body axis (N m).
    turbulence_time_s : float
        Its correlation time (s): the autocorrelation is ``exp(-|lag| / T)``.
    cg_offset_m : ndarray, shape (3,)
        Centre of gravity relative to the frame's geometric centre, body FRD (m).
    gyro_cutoff_hz : float
        Cutoff of the autopilot's 2nd-order Butterworth gyro low-pass (Hz); 0: no filter.
    sample_jitter_s : float
        Control samples are taken up to this long before the step boundary (s), uniformly; 0: on it.
    """

    gyro_noise_density_rad_s_rthz: float = 0.0
    vibration_rotor_rad_s: np.ndarray = field(default_factory=_zeros)
    vibration_blade_pass_rad_s: np.ndarray = field(default_factory=_zeros)
    blade_count: int = 2
    turbulence_torque_Nm: np.ndarray = field(default_factory=_zeros)
    turbulence_time_s: float = 0.1
    cg_offset_m: np.ndarray = field(default_factory=_zeros)
    gyro_cutoff_hz: float = 0.0
    sample_jitter_s: float = 0.0

    @property
    def vibrates(self) -> bool:
        return bool(np.any(self.vibration_rotor_rad_s) or np.any(self.vibration_blade_pass_rad_s))

    @property
    def turbulent(self) -> bool:
        return bool(np.any(self.turbulence_torque_Nm))

    @property
    def calm(self) -> bool:
        """Nothing on: the plants take their original path, bit for bit."""
        return not (self.senses or np.any(self.cg_offset_m))

    @property
    def senses(self) -> bool:
        """Something between the body rates and the sample, or turbulence (all but the CG offset)."""
        return (self.gyro_noise_density_rad_s_rthz > 0.0 or self.vibrates or self.turbulent
                or self.gyro_cutoff_hz > 0.0 or self.sample_jitter_s > 0.0)

    def key(self) -> tuple:
        """Hashable, for grouping scenarios that may share a batch plant."""
        return (self.gyro_noise_density_rad_s_rthz, self.vibration_rotor_rad_s.tobytes(),
                self.vibration_blade_pass_rad_s.tobytes(), self.blade_count, self.turbulence_torque_Nm.tobytes(),
                self.turbulence_time_s, self.cg_offset_m.tobytes(), self.gyro_cutoff_hz, self.sample_jitter_s)


@dataclass(frozen=True, kw_only=True, slots=True)
class Profile:
    """What a named environment sets: the white gyro noise (rad/s, per sample) and the rest."""

    gyro_noise_rad_s: float
    environment: EnvironmentSettings


#: ``outdoor_hover`` turbulence as angular acceleration per axis (rad/s^2, standard deviation): the
#: torque is the frame's principal inertia times it, so that the closed-loop rate figures land in the
#: real logs' range on vehicles of any size, as they do from 30 g to 3 kg (docs/environment.md).
OUTDOOR_HOVER_TURBULENCE_RAD_S2 = np.array([2.0, 2.0, 0.42])


def environment_profile(name: str, frame: Frame) -> Profile:
    """The settings of profile ``name`` (:data:`PROFILES`) for ``frame``.

    ``calm``: everything off. ``outdoor_hover``: calibrated against real flight logs
    (docs/environment.md, tests/companion/test_environment_calibration.py).
    """
    if name == "calm":
        return Profile(gyro_noise_rad_s=0.0, environment=EnvironmentSettings())
    if name != "outdoor_hover":
        raise ValueError(f"environment: expected one of {', '.join(PROFILES)}, found {name!r}")
    inertia = np.diag(np.asarray(frame.inertia_kg_m2, dtype=float))
    return Profile(
        gyro_noise_rad_s=0.0,
        environment=EnvironmentSettings(
            gyro_noise_density_rad_s_rthz=math.radians(0.015),
            vibration_rotor_rad_s=np.deg2rad([1.5, 1.5, 0.5]),
            vibration_blade_pass_rad_s=np.deg2rad([1.5, 1.5, 0.5]),
            blade_count=2,
            turbulence_torque_Nm=inertia * OUTDOOR_HOVER_TURBULENCE_RAD_S2,
            turbulence_time_s=0.025,
            gyro_cutoff_hz=40.0,
            sample_jitter_s=2.5e-4,
        ),
    )


def cg_moment_matrix(cg_offset_m: np.ndarray, thrust_per_speed_squared: np.ndarray) -> np.ndarray:
    """Moment of the thrust about an offset centre of gravity, per squared rotor speed, shape (3, l).

    The thrust ``T = sum_i k_i omega_i^2`` (N, along -z) acts at ``-c`` from the CG ``c`` (m, FRD):
    ``(-c) x (0, 0, -T) = (c_y, -c_x, 0) T`` (N m). Added to the effectiveness M it is the moment of
    the rotors about the true CG; ``c_z`` gives none (thrust along z).
    """
    c = np.asarray(cg_offset_m, dtype=float)
    return np.outer([c[1], -c[0], 0.0], thrust_per_speed_squared)


class NoiseStreams:
    """Samples of ``width`` per member and call, in each member's generator order: standard normal or,
    with ``uniform``, in [0, 1). Drawn in blocks of :data:`NOISE_BLOCK_STEPS` calls (a Generator fills
    arrays sequentially, so the blocks give the numbers of one call at a time)."""

    def __init__(self, generators: Sequence[np.random.Generator], width: int, *, uniform: bool = False) -> None:
        self._generators = list(generators)
        self._width = width
        self._uniform = uniform
        self._block = np.zeros((0, len(self._generators), width))
        self._next = 0

    def draw(self) -> np.ndarray:
        """Shape (C, width)."""
        if self._next == len(self._block):
            shape = (NOISE_BLOCK_STEPS, self._width)
            self._block = np.stack([g.random(shape) if self._uniform else g.standard_normal(shape)
                                    for g in self._generators], axis=1)
            self._next = 0
        sample = self._block[self._next]
        self._next += 1
        return sample


def stream_generators(seeds: Sequence[int], stream: int) -> list[np.random.Generator]:
    """One generator per member for environment stream ``stream`` >= 2: ``default_rng([seed, stream])``
    (the gyro noise draws from ``default_rng(seed)``, the accelerometer from ``[seed, 1]``), so enabling one
    piece changes no other piece's numbers."""
    return [np.random.default_rng([seed, stream]) for seed in seeds]


class Turbulence:
    """Ornstein-Uhlenbeck torque (N m) at the RK4 stages of each period (see the module docstring).

    Per period the boundary values ``b_j`` (j = 0..n, ``b_0`` the last period's end) are
    ``L [b_0; s xi_1; ..; s xi_n]`` with ``L[j, 0] = rho^j``, ``L[j, i] = rho^(j - i)`` (1 <= i <= j)
    and ``s = sigma sqrt(1 - rho^2)``; the stage values are the boundaries and the substep
    middles ``(b_j + b_{j+1}) / 2`` (linear in between), one matrix ``S L`` for the whole period.
    Starts stationary: ``b_0 ~ N(0, sigma^2)``.
    """

    def __init__(self, torque_std_Nm: np.ndarray, correlation_time_s: float, *, substeps: int, substep_s: float,
                 generators: Sequence[np.random.Generator]) -> None:
        if not correlation_time_s > 0.0:
            raise ValueError(f"turbulence_time_s: must be > 0, found {correlation_time_s!r}")
        n = substeps
        rho = math.exp(-substep_s / correlation_time_s)
        self._std = np.asarray(torque_std_Nm, dtype=float)
        self._innovation = self._std * math.sqrt(-math.expm1(-2.0 * substep_s / correlation_time_s))
        j = np.arange(n + 1)
        lag = j[:, None] - j[None, :]
        boundary = np.where(lag >= 0, rho ** np.maximum(lag, 0), 0.0)  # L, (n + 1, n + 1)
        stages = np.zeros((2 * n + 1, n + 1))  # S
        stages[0::2] = np.eye(n + 1)
        stages[1::2, :-1] += 0.5 * np.eye(n)
        stages[1::2, 1:] += 0.5 * np.eye(n)
        self._map = stages @ boundary
        self._substeps = n
        self.state = self._std * np.array([g.standard_normal(AXES) for g in generators])
        self._draws = NoiseStreams(generators, n * AXES)

    def stage_torques(self) -> np.ndarray:
        """This period's torque at the 2 n + 1 RK4 stages, shape (C, 2 n + 1, 3) (N m)."""
        drawn = self._draws.draw().reshape(-1, self._substeps, AXES) * self._innovation
        torques = self._map @ np.concatenate([self.state[:, None], drawn], axis=1)
        self.state = torques[:, -1]
        return torques


class RotorVibration:
    """Gyro vibration of the rotors (rad/s) at the boundaries of each period (see the module docstring):
    ``Re(sum_i (omega_i / omega_h,i)^2 sum_k z_i^k A_k e^(j theta_k,i))``, ``z_i = e^(j phi_i)``.

    Over a period the rotor speed is ``omega(t) = c + (omega_0 - c) e(t)``, ``e = exp(-t / T_m)``
    (the plants' closed-form motor lag), so the rotation angle is exact too:
    ``phi(t) = phi_0 + c t + (omega_0 - c) T_m (1 - e(t))``. Each member's generator gives one draw of
    ``7 l`` uniforms times 2 pi: the initial angles (l), then ``theta`` (2 l, 3), the rotor harmonic's rows first.
    """

    def __init__(self, settings: EnvironmentSettings, *, frame: Frame, times_s: np.ndarray,
                 generators: Sequence[np.random.Generator]) -> None:
        l = frame.motor_count
        tm = frame.motor_time_constant_s
        self._times_s = np.asarray(times_s, dtype=float)[None, :, None]  # (1, m, 1)
        self._decay = np.exp(-self._times_s / tm)
        self._turned = -np.expm1(-self._times_s / tm) * tm  # T_m (1 - e(t))
        self._hover_speed = np.sqrt(hover_speed_squared(frame))
        self._blades = settings.blade_count
        draws = np.array([g.random(l + 2 * l * AXES) for g in generators]) * (2.0 * math.pi)
        self.angle_rad = draws[:, :l]
        theta = draws[:, l:].reshape(-1, 2 * l, AXES)
        harmonics = np.stack([settings.vibration_rotor_rad_s, settings.vibration_blade_pass_rad_s])
        amplitude = np.repeat(harmonics, l, axis=0)  # (2 l, 3): the rotor harmonic's rows first
        # g = Re(sum_i a_i sum_k z_i^k A_k e^(j theta)), z = e^(j phi): one complex (2 l, 3) matrix per member.
        self._weights = amplitude * np.exp(1j * theta)

    def at(self, angle_rad: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
        """Vibration for rotor angles and speeds of shape (C, m, l), shape (C, m, 3) (rad/s)."""
        rotation = np.exp(1j * angle_rad) * (speed_rad_s / self._hover_speed) ** 2
        blade_pass = rotation * np.exp((1j * (self._blades - 1)) * angle_rad)
        return (np.concatenate([rotation, blade_pass], axis=2) @ self._weights).real

    def period(self, speed_rad_s: np.ndarray, command_rad_s: np.ndarray) -> np.ndarray:
        """Vibration at the period's boundaries after its start, shape (C, m, 3), for the rotor speeds at
        its start and the commanded speeds (C, l) (rad/s); advances the rotor angles."""
        gap = (speed_rad_s - command_rad_s)[:, None]
        command = command_rad_s[:, None]
        speeds = command + gap * self._decay
        angles = self.angle_rad[:, None] + command * self._times_s + gap * self._turned
        self.angle_rad = np.remainder(angles[:, -1], 2.0 * math.pi)  # keeps the angle's rounding small
        return self.at(angles, speeds)


class GyroLowPass:
    """PX4's gyro low-pass (:func:`~mixers.filters.prewarped_butterworth2`) on (C, n, 3) blocks of n raw
    samples, transposed direct form II.

    Per sample ``y = b0 x + s1``, ``s1 <- b1 x - a1 y + s2``, ``s2 <- b2 x - a2 y``; a block is linear in
    ``[s1, s2, x_1..x_n]``, so one (n + 2, n + 2) matrix (the recursion run on the unit vectors) gives
    ``[y_1..y_n, s1, s2]``. Starts settled at ``initial`` (C, 3): constant input, unit DC gain.
    """

    def __init__(self, cutoff_hz: float, sample_rate_hz: float, block: int, initial: np.ndarray) -> None:
        (b0, b1, b2), (_, a1, a2) = prewarped_butterworth2(cutoff_hz, sample_rate_hz, "gyro_cutoff_hz")
        basis = np.eye(block + 2)
        s1, s2 = basis[0], basis[1]
        rows = []
        for x in basis[2:]:
            y = b0 * x + s1
            s1, s2 = b1 * x - a1 * y + s2, b2 * x - a2 * y
            rows.append(y)
        self._map = np.array([*rows, s1, s2])
        self.state = np.stack([(1.0 - b0) * initial, (b2 - a2) * initial], axis=1)  # (C, 2, 3)

    def filter(self, raw: np.ndarray) -> np.ndarray:
        """Filtered samples for raw samples (C, n, 3); keeps the state."""
        out = self._map @ np.concatenate([self.state, raw], axis=1)
        self.state = out[:, -2:]
        return out[:, :-2]


def interpolate_at(series: np.ndarray, position: np.ndarray) -> np.ndarray:
    """``series`` (C, m + 1, 3) at fractional sample ``position`` (C,) in [0, m], linearly, shape (C, 3):
    the hat-function weights ``max(0, 1 - |position - j|)`` of the samples j = 0..m."""
    grid = np.arange(series.shape[1])
    weights = np.maximum(1.0 - np.abs(position[:, None] - grid), 0.0)
    return (weights[:, None] @ series)[:, 0]


class SampleJitter:
    """Sample delays ``delta ~ U[0, jitter_s)`` per member and period (s), from ``generators``."""

    def __init__(self, jitter_s: float, generators: Sequence[np.random.Generator]) -> None:
        self._jitter_s = jitter_s
        self._draws = NoiseStreams(generators, 1, uniform=True)

    def delays_s(self) -> np.ndarray:
        """This period's delays, shape (C,) (s)."""
        return self._jitter_s * self._draws.draw()[:, 0]


class Environment:
    """The environment of C members: stage torques for the integrator, and the gyro sample.

    Parameters
    ----------
    settings : EnvironmentSettings
    frame : Frame
    substeps, substep_s : int, float
        RK4 substeps per control period and their length (s).
    seeds : sequence of int, length C
        Each member's seed (streams 2-5: turbulence, vibration, jitter, raw gyro noise;
        :func:`stream_generators`).
    initial_rates_rad_s : ndarray, shape (C, 3)
        Body rates at t = 0, where the filter starts settled and the first jittered sample starts from.
    """

    def __init__(self, settings: EnvironmentSettings, frame: Frame, *, substeps: int, substep_s: float,
                 seeds: Sequence[int], initial_rates_rad_s: np.ndarray) -> None:
        n, h = substeps, substep_s
        if settings.sample_jitter_s > n * h:
            raise ValueError(f"sample_jitter_s: at most the control period {n * h:g} s, "
                             f"found {settings.sample_jitter_s!r}")
        self._substeps, self._substep_s = n, h
        self._noise_std_rad_s = settings.gyro_noise_density_rad_s_rthz * math.sqrt(0.5 / h)
        self._noise = None if self._noise_std_rad_s == 0.0 else NoiseStreams(stream_generators(seeds, 5), n * AXES)
        self.turbulence = None if not settings.turbulent else Turbulence(
            settings.turbulence_torque_Nm, settings.turbulence_time_s, substeps=n, substep_s=h,
            generators=stream_generators(seeds, 2))
        self.vibration = None if not settings.vibrates else RotorVibration(
            settings, frame=frame, times_s=np.arange(1, n + 1) * h, generators=stream_generators(seeds, 3))
        initial = np.array(initial_rates_rad_s, dtype=float)
        self.low_pass = None if settings.gyro_cutoff_hz <= 0.0 else GyroLowPass(
            settings.gyro_cutoff_hz, 1.0 / h, n, initial)
        self.jitter = None if settings.sample_jitter_s <= 0.0 else SampleJitter(
            settings.sample_jitter_s, stream_generators(seeds, 4))
        self._last = initial  # the (filtered) gyro at the period's start, (C, 3)

    def stage_torques(self) -> np.ndarray | None:
        """Turbulence torque at this period's RK4 stages, (C, 2 n + 1, 3) (N m); None without turbulence."""
        return None if self.turbulence is None else self.turbulence.stage_torques()

    def measure(self, boundary_rates_rad_s: np.ndarray, speed_rad_s: np.ndarray,
                command_rad_s: np.ndarray) -> np.ndarray:
        """The period's gyro sample (C, 3) (rad/s, before the plants' bias and white noise).

        Parameters
        ----------
        boundary_rates_rad_s : ndarray, shape (C, n, 3)
            Body rates at the substep ends.
        speed_rad_s, command_rad_s : ndarray, shape (C, l)
            Rotor speeds at the period's start and commanded speeds over it (rad/s).
        """
        raw = boundary_rates_rad_s
        if self.vibration is not None:
            raw = raw + self.vibration.period(speed_rad_s, command_rad_s)
        if self._noise is not None:
            raw = raw + self._noise_std_rad_s * self._noise.draw().reshape(raw.shape)
        gyro = raw if self.low_pass is None else self.low_pass.filter(raw)
        start, self._last = self._last, gyro[:, -1]
        if self.jitter is None:
            return self._last
        series = np.concatenate([start[:, None], gyro], axis=1)
        return interpolate_at(series, self._substeps - self.jitter.delays_s() / self._substep_s)
