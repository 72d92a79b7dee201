"""Campaign plots from the results table (matplotlib, imported only here and only when asked).

- ``heatmap.png``: median RMS error of adaptive over pseudo-inverse by faulted motor and
  remaining effectiveness, one panel per vehicle (needs ``fault_motor``, ``fault_effectiveness``
  and both allocators);
- ``recovery.png``: median recovery time against fault size ``1 - fault_effectiveness``;
- ``failure_boundary.png``: share of cases that stayed within the error bound against fault size,
  and the largest fault each allocator survives in every case.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mixers.errors import ConfigError

from .results import Table


class PlotsUnavailable(ConfigError):
    """matplotlib is not installed."""


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise PlotsUnavailable("plots: matplotlib is not installed (pip install matplotlib)") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_plots(table: Table, folder: Path) -> list[Path]:
    """Every plot the table has the columns for; returns the files written."""
    needed = {"fault_motor", "fault_effectiveness"}
    if not needed <= set(table):
        return []
    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    allocators = sorted(set(table["allocator"].tolist()))
    vehicles = sorted(set(table["vehicle"].tolist()))
    if {"adaptive", "pseudo_inverse"} <= set(allocators):
        written.append(_heatmap(plt, table, vehicles, folder / "heatmap.png"))
    written.append(_recovery(plt, table, vehicles, allocators, folder / "recovery.png"))
    written.append(_boundary(plt, table, vehicles, allocators, folder / "failure_boundary.png"))
    return written


def _save(plt, fig, path: Path) -> Path:
    temporary = path.with_name(f".{path.name}.tmp{path.suffix}")
    fig.savefig(temporary, dpi=90)
    plt.close(fig)
    temporary.replace(path)
    return path


def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if len(finite) else float("nan")


def _heatmap(plt, table: Table, vehicles: list[str], path: Path) -> Path:
    motors = sorted(set(table["fault_motor"].tolist()))
    levels = sorted(set(table["fault_effectiveness"].tolist()), reverse=True)
    fig, axes = plt.subplots(1, len(vehicles), figsize=(5.5 * len(vehicles), 4.5), squeeze=False)
    for ax, vehicle in zip(axes[0], vehicles, strict=True):
        ratio = np.full((len(motors), len(levels)), np.nan)
        for i, motor in enumerate(motors):
            for j, level in enumerate(levels):
                mask = ((table["vehicle"] == vehicle) & (table["fault_motor"] == motor)
                        & (table["fault_effectiveness"] == level))
                adaptive = _median(table["rms_error_rad_s"][mask & (table["allocator"] == "adaptive")])
                baseline = _median(table["rms_error_rad_s"][mask & (table["allocator"] == "pseudo_inverse")])
                ratio[i, j] = adaptive / baseline if baseline > 0 else np.nan
        image = ax.imshow(np.log10(ratio), cmap="RdBu_r", vmin=-1.0, vmax=1.0, aspect="auto")
        ax.set_xticks(range(len(levels)), [f"{100 * v:.0f}" for v in levels], rotation=90)
        ax.set_yticks(range(len(motors)), [str(m) for m in motors])
        ax.set_xlabel("remaining effectiveness of the faulted motor (%)")
        ax.set_ylabel("faulted motor")
        ax.set_title(vehicle)
        fig.colorbar(image, ax=ax, label="log10 RMS error, adaptive / pseudo-inverse")
    fig.suptitle("Adaptive vs pseudo-inverse (blue: adaptive better)")
    fig.tight_layout()
    return _save(plt, fig, path)


def _recovery(plt, table: Table, vehicles: list[str], allocators: list[str], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    size = 1.0 - table["fault_effectiveness"].astype(float)
    for vehicle in vehicles:
        for allocator in allocators:
            mask = (table["vehicle"] == vehicle) & (table["allocator"] == allocator)
            sizes = sorted(set(size[mask].tolist()))
            medians = [_median(table["recovery_time_s"][mask & (size == s)]) for s in sizes]
            ax.plot(100 * np.array(sizes), medians, "o-", label=f"{vehicle}, {allocator}")
    ax.set_xlabel("fault size: lost effectiveness (%)")
    ax.set_ylabel("median time to recover (s)")
    ax.set_title("Recovery time against fault size (unrecovered cases left out)")
    ax.grid(True)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(plt, fig, path)


def _boundary(plt, table: Table, vehicles: list[str], allocators: list[str], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    size = 1.0 - table["fault_effectiveness"].astype(float)
    for vehicle in vehicles:
        for allocator in allocators:
            mask = (table["vehicle"] == vehicle) & (table["allocator"] == allocator)
            sizes = np.array(sorted(set(size[mask].tolist())))
            share = np.array([np.mean(table["within_bounds"][mask & (size == s)]) for s in sizes])
            ax.plot(100 * sizes, 100 * share, "o-", label=f"{vehicle}, {allocator}")
    ax.set_xlabel("fault size: lost effectiveness (%)")
    ax.set_ylabel("cases within the error bound (%)")
    ax.set_title("Failure boundary")
    ax.set_ylim(-5, 105)
    ax.grid(True)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(plt, fig, path)
