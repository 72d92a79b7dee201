"""Campaign plots from the results table (matplotlib, imported only here and only when asked).

- ``heatmap.png``: median RMS error of adaptive over pseudo-inverse by faulted motor and
  remaining effectiveness, one panel per vehicle, model, allocation form and feedback law (needs
  ``fault_motor``, ``fault_effectiveness`` and both allocators);
- ``recovery.png``: median recovery time against fault size ``1 - fault_effectiveness``,
  one panel per model and allocation form, a line per vehicle, allocator and feedback law
  (:func:`line_groups`);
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
    if {"adaptive", "pseudo_inverse"} <= set(table["allocator"].tolist()):
        written.append(_heatmap(plt, table, heatmap_panels(table), folder / "heatmap.png"))
    size = 1.0 - table["fault_effectiveness"].astype(float)
    recovery = table["recovery_time_s"].astype(float)
    written.append(_by_fault_size(plt, table, folder / "recovery.png",
                                  statistic=lambda mask: _median(recovery[mask]), size=size,
                                  ylabel="median time to recover (s)",
                                  title="Recovery time against fault size (unrecovered cases left out)"))
    within = table["within_bounds"].astype(float)
    written.append(_by_fault_size(plt, table, folder / "failure_boundary.png",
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


def heatmap_panels(table: Table) -> list[tuple[str, str, str, str]]:
    """The heatmap's panels, sorted: each (vehicle, model, allocation form, feedback law) of the table."""
    return sorted(set(zip(table["vehicle"].tolist(), table["model"].tolist(), table["allocation_axes"].tolist(),
                          table["feedback"].tolist(), strict=True)))


def line_groups(table: Table, in_panel: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """The lines of a fault-size panel: one per (vehicle, allocator, feedback law) with cases in it.

    Parameters
    ----------
    table : Table
    in_panel : ndarray of bool, shape (cases,)
        The panel's rows.

    Returns
    -------
    list of (label, style, mask)
        ``label`` names the vehicle and allocator, and the feedback law where the panel has more than
        one; ``style`` is a matplotlib format (a line style per allocator); ``mask`` (cases,) the line's rows.
    """
    keys = list(zip(table["vehicle"].tolist(), table["allocator"].tolist(), table["feedback"].tolist(), strict=True))
    present = sorted({key for key, inside in zip(keys, in_panel.tolist(), strict=True) if inside})
    several_laws = len({law for _, _, law in present}) > 1
    lines = []
    for vehicle, allocator, law in present:
        mask = in_panel & np.array([key == (vehicle, allocator, law) for key in keys])
        label = f"{vehicle}, {allocator}" + (f", {law}" if several_laws else "")
        lines.append((label, _STYLES.get(allocator, "^-."), mask))
    return lines


#: Line format per allocator in the fault-size plots (others: ``^-.``).
_STYLES = {"adaptive": "o-", "pseudo_inverse": "s--"}


def _heatmap(plt: Any, table: Table, panels: list[tuple[str, str, str, str]], path: Path) -> Path:
    motors = sorted(set(table["fault_motor"].tolist()))
    levels = sorted(set(table["fault_effectiveness"].tolist()), reverse=True)
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6 * columns, 4.2 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    forms = set(table["allocation_axes"].tolist())
    laws = set(table["feedback"].tolist())
    for ax, (vehicle, model, form, law) in zip(axes.flat, panels, strict=False):
        ratio = np.full((len(motors), len(levels)), np.nan)
        panel = ((table["vehicle"] == vehicle) & (table["model"] == model) & (table["allocation_axes"] == form)
                 & (table["feedback"] == law))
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
        varying = [*([form] if len(forms) > 1 else []), *([law] if len(laws) > 1 else [])]
        ax.set_title(", ".join([vehicle, model, *varying]))
        fig.colorbar(image, ax=ax, label="log10 RMS error, adaptive / pseudo-inverse")
    fig.suptitle("Adaptive vs pseudo-inverse, median over fault times (blue: adaptive better)")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))  # room for the suptitle
    return _save(plt, fig, path)


def _by_fault_size(plt: Any, table: Table, path: Path, *, statistic: Callable[[np.ndarray], float],
                   size: np.ndarray, ylabel: str, title: str) -> Path:
    panels = sorted(set(zip(table["model"].tolist(), table["allocation_axes"].tolist(), strict=True)))
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6.5 * columns, 4.5 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (model, form) in zip(axes.flat, panels, strict=False):
        in_panel = (table["model"] == model) & (table["allocation_axes"] == form)
        for label, style, mask in line_groups(table, in_panel):
            sizes = sorted(set(size[mask].tolist()))
            values = [statistic(mask & (size == s)) for s in sizes]
            ax.plot(100 * np.array(sizes), values, style, label=label)
        ax.set_xlabel("fault size: lost effectiveness (%)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{model}, {form}" if len(panels) > len({p[0] for p in panels}) else model)
        ax.grid(True)
        ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))  # room for the suptitle
    return _save(plt, fig, path)
