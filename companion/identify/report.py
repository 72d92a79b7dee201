"""The verdict: which motor is weak, by a fixed statistical rule, and the ``--json`` contract.

Naming rule
-----------
With ``rho_i`` the effectiveness of motor i (against the nominal model, or the ratio to a healthy
flight with ``--baseline``) and ``sigma_i`` its uncertainty, the weakest motor ``w = argmin rho`` is
named only when its deficit ``d = 1 - rho_w`` satisfies both::

    d > K_SIGMA sigma_w      (not the spread of the flight: 3 standard errors, one-sided p < 0.002)
    d > MIN_DEFICIT          (not the repeatability of healthy flights)

:data:`MIN_DEFICIT` is set above what repeated healthy flights of one vehicle differ by: 0.4 % to
2.3 % per motor for CrazyPAD E8's healthy logs 01 and 02 against log 00 (same session, measured by
``companion identify``) and the about 3.5 % session drift of the motor shares the dataset documents.
It is a product constant, the same for every log. Otherwise: "no motor stands out".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .estimator import Estimate
from .log import FlightLog

K_SIGMA = 3.0
MIN_DEFICIT = 0.05


def weakest_motor(effectiveness: np.ndarray, uncertainty: np.ndarray) -> int | None:
    """1-based motor the rule names (module docstring), or None when no motor stands out."""
    w = int(np.argmin(effectiveness))
    deficit = 1.0 - float(effectiveness[w])
    if deficit > K_SIGMA * float(uncertainty[w]) and deficit > MIN_DEFICIT:
        return w + 1
    return None


@dataclass(frozen=True, kw_only=True, slots=True)
class Report:
    """The result of ``companion identify``: the contract's four keys and what they were made from."""

    log: FlightLog
    estimate: Estimate
    baseline_log: FlightLog | None
    baseline: Estimate | None
    effectiveness: np.ndarray
    uncertainty: np.ndarray
    frame: str

    @property
    def reference_label(self) -> str:
        """What the effectiveness is relative to, in words."""
        if self.baseline_log is not None:
            return f"against the healthy flight {self.baseline_log.path.name}"
        return f"against the nominal model of frame '{self.frame}'"

    @property
    def weakest_motor(self) -> int | None:
        return weakest_motor(self.effectiveness, self.uncertainty)

    def as_dict(self) -> dict[str, object]:
        """``--json``: ``effectiveness``, ``uncertainty``, ``weakest_motor``, ``samples_used`` (the
        contract), then the context."""
        def flight(log: FlightLog, estimate: Estimate) -> dict[str, object]:
            return {"log": str(log.path), "format": log.format, "sources": log.sources,
                    "rate_hz": round(estimate.rate_hz, 3), "learnt_s": round(estimate.learnt_s, 2),
                    "samples_used": estimate.samples_used,
                    "effectiveness_vs_nominal": [round(float(v), 4) for v in estimate.effectiveness],
                    "uncertainty_vs_nominal": [round(float(v), 4) for v in estimate.uncertainty]}

        return {
            "effectiveness": [round(float(v), 4) for v in self.effectiveness],
            "uncertainty": [round(float(v), 4) for v in self.uncertainty],
            "weakest_motor": self.weakest_motor,
            "samples_used": self.estimate.samples_used,
            "reference": "baseline" if self.baseline is not None else "nominal",
            "frame": self.frame,
            "rule": {"k_sigma": K_SIGMA, "min_deficit": MIN_DEFICIT},
            "flight": flight(self.log, self.estimate),
            "baseline": None if self.baseline is None or self.baseline_log is None
            else flight(self.baseline_log, self.baseline),
        }

    def text(self) -> str:
        """The human-readable report."""
        lines = [f"{self.log.path}: {self.estimate.samples_used} samples learnt at {self.estimate.rate_hz:.1f} Hz, "
                 f"{self.estimate.learnt_s:.1f} s of flight",
                 f"effectiveness {self.reference_label} (1.0 = as healthy):"]
        for i, (value, spread) in enumerate(zip(self.effectiveness, self.uncertainty, strict=True)):
            lines.append(f"  motor {i + 1}: {value:.3f} +- {spread:.3f}")
        named = self.weakest_motor
        if named is None:
            lines.append("no motor stands out")
        else:
            lines.append(f"weakest motor: {named} ({100.0 * (1.0 - self.effectiveness[named - 1]):.1f} % below, "
                         f"rule: more than {K_SIGMA:g} sigma and {100.0 * MIN_DEFICIT:g} %)")
        if self.baseline is None:
            lines.append("note: against the nominal model a real airframe's trim asymmetry (CG offset, yaw trim) "
                         "reads as loss; give --baseline HEALTHY_LOG of the same vehicle")
        return "\n".join(lines)
