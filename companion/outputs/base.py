"""The seam between the control loop and an autopilot (docs/outputs.md has the whole protocol).

An output says which message carries the rate samples, turns each validated sample into the
messages the autopilot acts on, and tells replay which of the companion's own messages to
compare (as their wire bits). The loop around it (lock-on, sample validation, gaps, stale
telemetry, health) is the same for every autopilot. Messages are what the output's link
carries: pymavlink messages for the MAVLink outputs, DDS samples (:mod:`ddsio.px4_msgs`) for
``px4-dds``, whose link is its own (:data:`companion.outputs.OUTPUTS` says which).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.actuation import SquaredSpeeds
from mixers.scenario import resolve_scenario_path

#: STATUSTEXT prefix the service logs at start; replay reads the output's name from it.
OUTPUT_TEXT_PREFIX = "companion: output "


def output_text(name: str) -> str:
    """The STATUSTEXT that names the output in the tlog (fits one 50-character chunk)."""
    return f"{OUTPUT_TEXT_PREFIX}{name}"


#: STATUSTEXT prefix of the scenario the service flies, sent right after the output's; replay loads it.
SCENARIO_TEXT_PREFIX = "companion: scenario "


def scenario_text(name_or_path: str | Path) -> str:
    """The STATUSTEXT that names the scenario in the tlog: a shipped scenario by its name, any other
    file by its absolute path (MAVLink 2 chunks when longer than 50 characters).

    Raises
    ------
    ConfigError
        No such file and no such shipped scenario.
    """
    path = resolve_scenario_path(name_or_path).resolve()
    shipped = resources.files("mixers.scenarios") / f"{path.stem}.yaml"
    shipped_here = shipped.is_file() and Path(str(shipped)).resolve() == path
    return f"{SCENARIO_TEXT_PREFIX}{path.stem if shipped_here else path}"


def float32_bits(values: object) -> np.ndarray:
    """The float32 wire values of ``values`` as uint32 (bit-for-bit comparison)."""
    return np.asarray(values, dtype=np.float32).view(np.uint32)


@dataclass(frozen=True, slots=True)
class EstimateJob:
    """``function(*args, **kwargs)``: an ``EFF_i`` estimate to run in a worker process (all picklable)."""

    function: Callable[..., np.ndarray]
    args: tuple[Any, ...]
    kwargs: dict[str, Any]

    def __call__(self) -> np.ndarray:
        return self.function(*self.args, **self.kwargs)


@dataclass(slots=True)
class TrajectoryRecorder:
    """Per-step x, x_r, r, u, theta_hat and tilt for --trajectory / --plot (bounded)."""

    max_rows: int
    t_s: list[float] = field(default_factory=list)
    rows: list[np.ndarray] = field(default_factory=list)
    theta: list[np.ndarray] = field(default_factory=list)
    tilt_rad: list[float] = field(default_factory=list)

    def record(self, t_s: float, *, x: np.ndarray, x_r: np.ndarray, r: np.ndarray, u: np.ndarray,
               theta_hat: np.ndarray, tilt_rad: float = float("nan")) -> None:
        if len(self.t_s) < self.max_rows:
            self.t_s.append(t_s)
            self.rows.append(np.concatenate([x, x_r, r, u]))
            self.theta.append(theta_hat)
            self.tilt_rad.append(tilt_rad)


class AutopilotOutput(Protocol):
    """One autopilot output (one implementation per file in this package).

    Attributes
    ----------
    name : str                 config ``output:`` value
    fallback_allocation : str  what flies while the monitor has frozen adaptation (for STATUSTEXT)
    sample_message_id : int or None  the MAVLink message that carries rate samples (None: they come
                               on the output's own link, :meth:`ControlLoop.handle_input`)
    operator_message_ids : frozenset  MAVLink messages from operators this output takes itself
                               (:meth:`observe`), e.g. SET_ATTITUDE_TARGET attitude setpoints
    owns_actuators : bool      its commands drive the actuators now (px4-dds: PX4 armed in offboard)
    motor_count : int
    eta0, eta0_max : float     learning rate in use (0 when not adapting) and its bound (19)
    checkpoint_M : (n, l)      the effectiveness theta_hat (l x n) belongs to (checkpoint fingerprint)
    speeds                     what the recorded ``u`` is (squared speeds about hover or absolute)
    safe_radius : float        radius of theta_hat's safe set (the projection radius; :mod:`mixers.safe_adaptation`)
    applied_u : (l,)           squared rotor speeds about hover the last response applied ((rad/s)^2)
    adapted : bool             the last response learnt from the step that led to it
    recorder                   optional per-step recorder (set by the service)
    events                     (MAV_SEVERITY, text) the output wants sent as STATUSTEXT
    """

    name: ClassVar[str]
    fallback_allocation: str  # what flies while adaptation is frozen, for STATUSTEXT
    sample_message_id: int | None
    operator_message_ids: frozenset[int]
    motor_count: int
    eta0: float
    eta0_max: float
    checkpoint_M: np.ndarray
    speeds: SquaredSpeeds
    safe_radius: float
    applied_u: np.ndarray
    recorder: TrajectoryRecorder | None
    saturated: bool  # the last response was clipped to a limit
    events: deque[tuple[int, str]]  # (MAV_SEVERITY, text) to send as STATUSTEXT; the loop's queue

    @property
    def adapted(self) -> bool:
        """The last response learnt from its step (ADAPT: learning)."""
        ...

    @property
    def owns_actuators(self) -> bool:
        """Its commands drive the actuators now (else :meth:`standby` answers the samples)."""
        ...

    @property
    def last_error_norm_rad_s(self) -> float:
        """``||x - x_r||`` (rad/s) of the last response."""
        ...

    def read_sample(self, msg: Any) -> tuple[float, float, float, float] | None:
        """``(t_s, p, q, r)`` (s on the autopilot clock, rad/s) of a sample message, None if it is none."""
        ...

    def respond(self, msg: Any, *, t_s: float, x: np.ndarray, r: np.ndarray,
                reference_t_s: float, target: tuple[int, int], adapt: bool = True) -> list[Any]:
        """Messages answering one validated sample ``msg`` (rates ``x``, the loop's rate command ``r``,
        which an output that flies attitude replaces by its own); learn from the step that led to it
        only if ``adapt`` (the sample gate's verdict)."""
        ...

    def standby(self, msg: Any) -> list[Any]:
        """Messages answering a rate sample while the output does not own the actuators."""
        ...

    def observe(self, msg: Any) -> list[Any]:
        """Anything else the output takes: on its own link (status, attitude, setpoints) or an
        operator's message of :attr:`operator_message_ids`; returns the messages to send."""
        ...

    def settle(self) -> None:
        """After the response left: the bookkeeping only the next sample needs (the numbers are
        the same if it is skipped, it then runs when the next sample comes)."""
        ...

    def fall_back(self, theta_hold: np.ndarray) -> None:
        """Fixed allocation from the next response on, the estimate held at ``theta_hold``."""
        ...

    def resume_adaptation(self) -> None:
        """Adaptive allocation again, from the held estimate."""
        ...

    def resync(self, x: np.ndarray) -> None:
        """A gap or a reboot: do not learn across it."""
        ...

    @property
    def theta_hat(self) -> np.ndarray:
        """Current estimate, shape (l, n); a copy."""
        ...

    def restore(self, theta_hat: np.ndarray) -> None:
        ...

    def compared(self, msg: Any) -> tuple[tuple[int, ...], np.ndarray] | None:
        """``(key, float32 bits)`` of a message this output sends, None for any other message.

        Replay matches recorded and recomputed messages by key and compares the bits."""
        ...

    def motor_commands(self, msg: Any) -> tuple[int, int, np.ndarray] | None:
        """``(sample key, first motor index, normalised commands)`` a message of this output carries,
        None if it carries none (replay's per-motor statistics)."""
        ...

    def report(self) -> dict[str, object]:
        """Output-specific state for the run summary and the health file (JSON values)."""
        ...

    def effectiveness_estimate(self) -> np.ndarray:
        """``EFF_i``, shape (l,): the per-motor effectiveness the estimate implies."""
        ...

    @property
    def effectiveness_is_costly(self) -> bool:
        """:meth:`effectiveness_estimate` costs too much for the event loop (a linear programme):
        the service runs :meth:`effectiveness_job` in a worker process instead."""
        ...

    def effectiveness_job(self) -> EstimateJob:
        """What :meth:`effectiveness_estimate` computes now, as a picklable call."""
        ...

    def health_messages(self, mav: mavlink.MAVLink, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        """EFF_i (NAMED_VALUE_FLOAT; ``effectiveness`` if given, else the estimate now) and THETA_i
        (DEBUG_VECT, row i) health telemetry."""
        ...


class MavlinkOutput:
    """What the outputs whose samples and commands travel on the MAVLink link share: they own the
    actuators whenever they answer, take no operator messages themselves and nothing else."""

    sample_message_id: int | None
    operator_message_ids: frozenset[int] = frozenset()
    owns_actuators = True

    def standby(self, msg: Any) -> list[Any]:
        """Nothing: a MAVLink output owns the actuators whenever it answers."""
        return []

    def observe(self, msg: Any) -> list[Any]:
        """A MAVLink output learns everything from its sample messages."""
        return []

    def report(self) -> dict[str, object]:
        return {}
