"""``companion identify --plot``: the estimate over time beside the rates and the outputs (needs matplotlib)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_writer
from ..trajectory import require_plotting
from .report import Report


def plot_report(report: Report, path: str | Path) -> None:
    """Rates (deg/s), motor commands (0..1 of range) and EFF_i against the nominal model over time, the
    final figures (and the baseline's, with ``--baseline``) as horizontal lines; written atomically."""
    require_plotting("--plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, estimate = report.log, report.estimate
    fig, axes = plt.subplots(3, 1, figsize=(10, 11), sharex=True)
    for i, name in enumerate(("p", "q", "r")):
        axes[0].plot(log.t_s, np.rad2deg(log.rates_rad_s[:, i]), lw=0.7, label=name)
    axes[0].set_ylabel("body rate (deg/s, FRD)")
    for i in range(log.motor_count):
        known = np.isfinite(log.motors_norm[:, i])  # outputs may come at a lower rate than the rates
        axes[1].plot(log.t_s[known], log.motors_norm[known, i], lw=0.7, label=f"motor {i + 1}")
    axes[1].set_ylabel("motor command (0..1 of range)")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(log.motor_count):
        colour = colours[i % len(colours)]
        axes[2].plot(estimate.t_s, estimate.history[:, i], color=colour, lw=1.0, label=f"EFF_{i + 1}")
        axes[2].axhline(estimate.effectiveness[i], color=colour, ls="--", lw=0.8)
        if report.baseline is not None:
            axes[2].axhline(report.baseline.effectiveness[i], color=colour, ls=":", lw=0.8)
    named = report.weakest_motor
    verdict = "no motor stands out" if named is None else f"weakest motor: {named}"
    relative = ", ".join(f"{v:.3f}+-{s:.3f}" for v, s in zip(report.effectiveness, report.uncertainty, strict=True))
    axes[2].set_ylabel("EFF_i against the nominal model")
    axes[2].set_title(f"{report.reference_label}: {relative}; {verdict}", fontsize="small")
    axes[2].set_xlabel("log time (s)")
    for ax in axes:
        ax.grid(True)
        ax.legend(loc="upper right", fontsize="small", ncol=3)
    fig.suptitle(f"companion identify {log.path.name} (frame {report.frame}; dashed: estimate, dotted: baseline)")
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_writer(path, "wb") as handle:
            fig.savefig(handle, dpi=90, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
