"""A closed-loop run as arrays, its summary metrics, CSV and plot.

Shared by the offline simulator, the live service (``--trajectory``) and the
demo; it imports neither.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixers.actuation import SquaredSpeeds
from mixers.controller import RateController
from mixers.design import Design
from mixers.estimation import effectiveness_from_theta
from mixers.geometry import Frame
from mixers.health import HealthEstimator
from mixers.scenario import AXES, Scenario
from mixers.virtual_inputs import VirtualInputs

from .atomic import atomic_writer


@dataclass(frozen=True, kw_only=True, slots=True)
class Trajectory:
    """A closed-loop run, one row per control step k = 0..N-1.

    Attributes
    ----------
    t_s : (N,)          time k / rate_hz
    x : (N, n)          measured rates x(k), rad/s
    x_r : (N, n)        reference-model state x_r(k), rad/s
    r : (N, n)          command r(k), rad/s
    u : (N, l)          actuator command u(k), squared rotor speeds (rad/s)^2 as ``speeds`` says
    theta_hat : (N, l, n_v) estimate used for u(k)
    effectiveness : (N, l) true Lambda diagonal in effect at step k
    speeds : SquaredSpeeds  ``u`` about hover (moments) or absolute (moments and thrust)
    specific_force_z_m_s2 : (N,)  accelerometer body-z specific force seen at step k (NaN: none)
    tilt_rad : (N,)     angle of the body z axis from vertical at step k (NaN: not modelled)
    true_rates_rad_s : (N, n)  the plant's true body rates at step k (NaN: not modelled apart from the measurement)
    chain : dict or None  what the live control chain did (:func:`companion.simulation.simulate`): its
                        counters and events; None when the controller was stepped without it
    saturated : (N,) bool or None  the controller clipped (or could not allocate) some motor at step k
                        (:attr:`mixers.controller.ControlOutput.saturated`); None: not recorded
    quiet_weight : (N,) or None  a feedback law that hands over mid-flight (``indi_on_demand``,
                        :class:`mixers.feedback.base.HandoverLaw`): its quiet-phase weight ``phi`` at step k, 0..1,
                        NaN where its second law (INDI) did not fly; None: no such law
    """

    t_s: np.ndarray
    x: np.ndarray
    x_r: np.ndarray
    r: np.ndarray
    u: np.ndarray
    theta_hat: np.ndarray
    effectiveness: np.ndarray
    speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER
    specific_force_z_m_s2: np.ndarray | None = None
    tilt_rad: np.ndarray | None = None
    true_rates_rad_s: np.ndarray | None = None
    chain: dict[str, object] | None = None
    saturated: np.ndarray | None = None
    quiet_weight: np.ndarray | None = None

    @property
    def handed_over(self) -> np.ndarray | None:
        """(N,) bool: the second law of a law that hands over flew at step k (``quiet_weight`` not NaN); None: no
        such law."""
        return None if self.quiet_weight is None else ~np.isnan(self.quiet_weight)

    @property
    def error_norm_rad_s(self) -> np.ndarray:
        """||x(k) - x_r(k)|| for each k, shape (N,)."""
        return np.linalg.norm(self.x - self.x_r, axis=1)

    def effectiveness_estimate(self, inputs: VirtualInputs, frame: Frame) -> np.ndarray:
        """``EFF_i`` at the end of the run, as the live loop reports it: for ``moments_and_thrust`` the
        health estimate of :class:`mixers.health.HealthEstimator` replayed over every step (measured rates,
        commanded absolute squared speeds, measured ``f_z``); for ``moments`` read off the final
        theta_hat (:func:`mixers.estimation.effectiveness_from_theta`)."""
        if inputs.axis_count == inputs.M.shape[0]:
            return effectiveness_from_theta(inputs.M, self.theta_hat[-1])
        steps = len(self.t_s)
        period_s = float(self.t_s[1] - self.t_s[0]) if steps > 1 else 1.0
        health = HealthEstimator(inputs, frame, 1.0 / period_s)
        force = self.specific_force_z_m_s2
        for k in range(steps - 1):
            health.step(self.x[k], self.x[k + 1], self.u[k], None if force is None else force[k])
        return health.estimate()

    def summary(self, *, eta0: float | None, design: Design, inputs: VirtualInputs | None = None,
                effectiveness_estimate: np.ndarray | None = None) -> dict[str, object]:
        """The metrics ``companion simulate --json`` prints; ``eta0_max`` is the bound for the
        allocated inputs (19) or (19'), ``max_tilt_deg`` only where the plant has an attitude."""
        error = self.error_norm_rad_s
        summary: dict[str, object] = {
            "eta0": eta0,
            "eta0_max": design.eta0_max if inputs is None else inputs.eta0_max,
            "steps": len(self.t_s),
            "rms_error_rad_s": float(np.sqrt(np.mean(error**2))),
            "final_error_rad_s": float(error[-1]),
            "max_error_rad_s": float(error.max()),
            "theta_hat": self.theta_hat[-1].tolist(),
        }
        if effectiveness_estimate is not None:
            summary["effectiveness_estimate"] = [float(v) for v in effectiveness_estimate]
        if self.tilt_rad is not None and np.all(np.isfinite(self.tilt_rad)):
            summary["max_tilt_deg"] = float(np.rad2deg(self.tilt_rad.max()))
        if self.quiet_weight is not None:
            summary["handover"] = self._handover_summary(self.quiet_weight)
        summary["live_chain"] = self.chain if self.chain is not None else {
            "off": "the controller was stepped without the sample gate, the monitor and the projection radius"}
        return summary

    def _handover_summary(self, quiet_weight: np.ndarray) -> dict[str, float | None]:
        """When the second law took over (s; None: never), when its quiet phase first eased it fully
        (``phi`` = 1; None: never), and ``phi`` after the switch: at the end (None: the law no longer
        flies), the mean, and the share of those steps fully eased."""
        after = np.flatnonzero(~np.isnan(quiet_weight))
        if after.size == 0:
            return dict.fromkeys(("switch_at_s", "fully_eased_at_s", "quiet_weight_final",
                                  "quiet_weight_mean_after_switch", "fully_eased_share_after_switch"))
        phi = quiet_weight[after]
        eased = np.flatnonzero(phi == 1.0)
        return {"switch_at_s": float(self.t_s[after[0]]),
                "fully_eased_at_s": float(self.t_s[after[eased[0]]]) if eased.size else None,
                "quiet_weight_final": float(phi[-1]) if after[-1] == len(self.t_s) - 1 else None,
                "quiet_weight_mean_after_switch": float(np.mean(phi)),
                "fully_eased_share_after_switch": float(np.mean(phi == 1.0))}

    def write_csv(self, path: str | Path) -> None:
        """Columns ``t, x_1..x_n, xr_1..xr_n, u_1..u_l``; written by :func:`companion.atomic.atomic_writer`."""
        path = Path(path)
        n, l = self.x.shape[1], self.u.shape[1]
        header = ["t", *(f"x_{i + 1}" for i in range(n)), *(f"xr_{i + 1}" for i in range(n)),
                  *(f"u_{i + 1}" for i in range(l))]
        with atomic_writer(path, newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(header)
            for row in np.column_stack([self.t_s, self.x, self.x_r, self.u]):
                writer.writerow([repr(float(v)) for v in row])


def read_trajectory_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a trajectory CSV by name (for comparisons and tests)."""
    with Path(path).open(newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, i] for i, name in enumerate(rows[0])}


class PlottingUnavailableError(ImportError):
    """matplotlib is not installed: plotting is the optional ``plot`` extra."""


def require_plotting(option: str = "plotting") -> None:
    """Raise :class:`PlottingUnavailableError` (one line, naming ``option``) without matplotlib."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise PlottingUnavailableError(
            f"{option}: needs matplotlib, which is not installed "
            "(pip install 'adaptive-allocation-companion[plot]')") from None


def plotting_available() -> bool:
    try:
        require_plotting()
    except PlottingUnavailableError:
        return False
    return True


def plot_trajectory(trajectory: Trajectory, path: str | Path, *, title: str = "") -> None:
    """Rates against the reference model (like the paper's Figs. 1-3) and the rows of
    theta_hat (Figs. 4-5), saved as an image. Needs the ``plot`` extra (matplotlib)."""
    require_plotting()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ("roll rate p", "pitch rate q", "yaw rate r")
    l = trajectory.u.shape[1]
    fig, axes = plt.subplots(AXES + 2, 1, figsize=(9, 13), sharex=True)
    for i, ax in enumerate(axes[:AXES]):
        ax.plot(trajectory.t_s, np.rad2deg(trajectory.x[:, i]), label="x (vehicle)")
        ax.plot(trajectory.t_s, np.rad2deg(trajectory.x_r[:, i]), "--", label="x_r (reference model)")
        ax.set_ylabel(f"{labels[i]} (deg/s)")
        ax.legend(loc="lower right")
        ax.grid(True)
    half = (l + 1) // 2
    for ax, rows in ((axes[AXES], range(half)), (axes[AXES + 1], range(half, l))):
        for i in rows:
            for j in range(trajectory.theta_hat.shape[2]):
                ax.plot(trajectory.t_s, trajectory.theta_hat[:, i, j], label=f"theta_hat[{i + 1},{j + 1}]")
        ax.set_ylabel(f"theta_hat rows {rows.start + 1}-{rows.stop}")
        ax.legend(loc="upper right", ncol=3, fontsize="small")
        ax.grid(True)
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_writer(path, "wb") as handle:
            fig.savefig(handle, dpi=90, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)


def run_summary(trajectory: Trajectory, scenario: Scenario, controller: RateController) -> dict[str, object]:
    """``simulate --json`` / ``demo --json`` metrics of a run flown by ``controller``: its learning
    rate (0 for a static allocator), the bound for its inputs and the final ``EFF_i``."""
    estimate = trajectory.effectiveness_estimate(controller.inputs, scenario.frame)
    return trajectory.summary(eta0=controller.allocator.learning_rate, design=controller.design,
                              inputs=controller.inputs, effectiveness_estimate=estimate)
