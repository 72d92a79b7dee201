"""Campaign plots from the results table (matplotlib, imported only here and only when asked).

- ``heatmap.png``: median RMS error of adaptive over pseudo-inverse by faulted motor and
  remaining effectiveness, one panel per vehicle, model and allocation form (needs
  ``fault_motor``, ``fault_effectiveness`` and both allocators);
- ``recovery.png``: median recovery time against fault size ``1 - fault_effectiveness``,
  one panel per model and allocation form, a line per vehicle and allocator;
- ``failure_boundary.png``: share of cases that stayed within the error bound against fault size,
  laid out as ``recovery.png``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mixers.errors import ConfigError

from .results import Table

#: RMS errors below this (rad/s) are rounding, not tracking error.
_EXACT_RAD_S = 1e-9


class PlotsUnavailable(ConfigError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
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
    panels = sorted(set(zip(table["vehicle"].tolist(), table["model"].tolist(), table["allocation_axes"].tolist(),
                            strict=True)))
    if {"adaptive", "pseudo_inverse"} <= set(allocators):
        written.append(_heatmap(plt, table, panels, folder / "heatmap.png"))
    size = 1.0 - table["fault_effectiveness"].astype(float)
    recovery = table["recovery_time_s"].astype(float)
    written.append(_by_fault_size(plt, table, allocators, folder / "recovery.png",
                                  statistic=lambda mask: _median(recovery[mask]), size=size,
                                  ylabel="median time to recover (s)",
                                  title="Recovery time against fault size (unrecovered cases left out)"))
    within = table["within_bounds"].astype(float)
    written.append(_by_fault_size(plt, table, allocators, folder / "failure_boundary.png",
                                  statistic=lambda mask: 100.0 * float(np.mean(within[mask])), size=size,
                                  ylabel="cases within the error bound (%)", title="Failure boundary"))
    return written


def _save(plt: Any, fig: Any, path: Path) -> Path:
    temporary = path.with_name(f".{path.name}.tmp{path.suffix}")
    fig.savefig(temporary, dpi=90)
    plt.close(fig)
    temporary.replace(path)
    return path


def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if len(finite) else float("nan")


def _heatmap(plt: Any, table: Table, panels: list[tuple[str, str, str]], path: Path) -> Path:
    motors = sorted(set(table["fault_motor"].tolist()))
    levels = sorted(set(table["fault_effectiveness"].tolist()), reverse=True)
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6 * columns, 4.2 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    forms = set(table["allocation_axes"].tolist())
    for ax, (vehicle, model, form) in zip(axes.flat, panels, strict=False):
        ratio = np.full((len(motors), len(levels)), np.nan)
        panel = (table["vehicle"] == vehicle) & (table["model"] == model) & (table["allocation_axes"] == form)
        for i, motor in enumerate(motors):
            for j, level in enumerate(levels):
                mask = panel & (table["fault_motor"] == motor) & (table["fault_effectiveness"] == level)
                adaptive = _median(table["rms_error_rad_s"][mask & (table["allocator"] == "adaptive")])
                baseline = _median(table["rms_error_rad_s"][mask & (table["allocator"] == "pseudo_inverse")])
                # Both at rounding level (no fault on the linear model): no difference to show.
                exact = max(adaptive, baseline) < _EXACT_RAD_S
                ratio[i, j] = 1.0 if exact else adaptive / baseline if baseline > 0 else np.nan
        image = ax.imshow(np.log10(ratio), cmap="RdBu_r", vmin=-3.0, vmax=3.0, aspect="auto")
        ax.set_xticks(range(len(levels)), [f"{100 * v:.0f}" for v in levels], rotation=90)
        ax.set_yticks(range(len(motors)), [str(m) for m in motors])
        ax.set_xlabel("remaining effectiveness of the faulted motor (%)")
        ax.set_ylabel("faulted motor")
        ax.set_title(f"{vehicle}, {model}" + (f", {form}" if len(forms) > 1 else ""))
        fig.colorbar(image, ax=ax, label="log10 RMS error, adaptive / pseudo-inverse")
    fig.suptitle("Adaptive vs pseudo-inverse, median over fault times (blue: adaptive better)")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))  # room for the suptitle
    return _save(plt, fig, path)


def _by_fault_size(plt: Any, table: Table, allocators: list[str], path: Path, *,
                   statistic: Callable[[np.ndarray], float], size: np.ndarray, ylabel: str, title: str) -> Path:
    panels = sorted(set(zip(table["model"].tolist(), table["allocation_axes"].tolist(), strict=True)))
    vehicles = sorted(set(table["vehicle"].tolist()))
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6.5 * columns, 4.5 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (model, form) in zip(axes.flat, panels, strict=False):
        in_panel = (table["model"] == model) & (table["allocation_axes"] == form)
        for vehicle in vehicles:
            for allocator in allocators:
                mask = in_panel & (table["vehicle"] == vehicle) & (table["allocator"] == allocator)
                sizes = sorted(set(size[mask].tolist()))
                values = [statistic(mask & (size == s)) for s in sizes]
                ax.plot(100 * np.array(sizes), values, "o-" if allocator == "adaptive" else "s--",
                        label=f"{vehicle}, {allocator}")
        ax.set_xlabel("fault size: lost effectiveness (%)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{model}, {form}" if len(panels) > len({p[0] for p in panels}) else model)
        ax.grid(True)
        ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))  # room for the suptitle
    return _save(plt, fig, path)
