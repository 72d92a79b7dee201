"""Running a campaign: fixed chunks of cases, an engine that maps them, resumable output.

The cases are split into chunks once, from the spec alone (cases of one vehicle,
model, allocation form and feedback law, ``chunk_size`` at a time), so a chunk's rows
are the same whatever engine or worker count computes it. Each finished chunk is
written atomically to ``OUT/chunks/``; a rerun with the same spec skips the chunks
already there, and the table ``OUT/results.parquet`` (or ``.csv``) is assembled from
all chunks at the end.

Within a chunk the cases whose allocator has a batch form (:data:`mixers.batch.BATCH_ALLOCATORS`)
run as one batch. The others (the autopilots' allocators ``px4``, ``ardupilot``, ``wls``,
``wls_lms`` and ``oracle``, which :func:`mixers.batch.run_batch` refuses) fly one at a time
through :func:`companion.simulation.simulate` without the live chain, as a batch steps the
controller, and give the same columns by the same definitions (:func:`single_figures`): so a
campaign can set the product beside an autopilot's rate loop with that autopilot's allocation.

Engines
-------
``local``
    In this process (``--workers 1``) or a pool of worker processes on this machine.
``dask``
    Dask ``distributed``: a local cluster of worker processes started and stopped
    here, or the cluster whose scheduler address is given (``--scheduler tcp://host:8786``).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import TextIO

import numpy as np

from mixers.batch import BATCH_ALLOCATORS, BatchResult, recovery_times, run_batch
from mixers.errors import ConfigError
from mixers.scenario import Scenario

from ..atomic import write_atomic
from ..simulation import simulate
from .results import Table, concatenate, read_table, table_suffix, write_table
from .spec import CampaignSpec

ENGINES = ("local", "dask", "ray")
MANIFEST_FORMAT = "companion-campaign/1"

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, slots=True)
class Chunk:
    index: int
    cases: np.ndarray  # case numbers, ascending


#: The table's columns of figures, in order; then ``within_bounds`` and ``EFF_1..EFF_l``.
FIGURES = ("eta0", "eta0_max", "rms_error_rad_s", "final_error_rad_s", "max_error_rad_s", "peak_rate_rad_s",
           "recovery_time_s", "saturation_count")


def plan_chunks(spec: CampaignSpec) -> list[Chunk]:
    """Cases grouped by (vehicle, model, allocation form, feedback law) in order of first appearance,
    then cut into runs of ``chunk_size``."""
    keys = list(zip(spec.columns["vehicle"].tolist(), spec.columns["model"].tolist(),
                    spec.columns["allocation_axes"].tolist(), spec.columns["feedback"].tolist(), strict=True))
    groups: dict[tuple, list[int]] = {}
    for case, key in enumerate(keys):
        groups.setdefault(key, []).append(case)
    chunks: list[Chunk] = []
    for cases in groups.values():
        for start in range(0, len(cases), spec.chunk_size):
            chunks.append(Chunk(index=len(chunks), cases=np.array(cases[start:start + spec.chunk_size])))
    return chunks


def motor_columns(spec: CampaignSpec) -> int:
    return max(base.frame.motor_count for base in spec.bases.values())


def run_chunk(spec: CampaignSpec, cases: np.ndarray) -> Table:
    """Simulate the cases and return their rows. Pure: no I/O.

    The cases of a batch allocator run as one batch (:func:`mixers.batch.run_batch`), the others one
    at a time (:func:`single_figures`); the rows are in the order of ``cases`` either way.
    """
    scenarios = [spec.scenario(int(c)) for c in cases]
    count = len(cases)
    start = spec.columns["fault_time_s"][cases].astype(float) if spec.has_fault else np.full(count, np.nan)
    batched = np.flatnonzero([scenario.allocator_name in BATCH_ALLOCATORS for scenario in scenarios])
    motors = motor_columns(spec)
    figures: dict[str, np.ndarray] = {name: np.full(count, np.nan) for name in FIGURES}
    figures["saturation_count"] = np.zeros(count, dtype=np.int64)
    figures["effectiveness"] = np.full((count, motors), np.nan)
    if len(batched):
        metrics = spec.metrics
        result = run_batch([scenarios[i] for i in batched],
                           eta0_fraction=np.array([spec.eta0_fraction(int(cases[i])) for i in batched]),
                           recovery_start_s=start[batched], recovery_threshold_rad_s=metrics.recovery_threshold_rad_s,
                           recovery_hold_s=metrics.recovery_hold_s)
        _put(figures, batched, batch_figures(result))
    for i in sorted(set(range(count)) - set(batched.tolist())):
        _put(figures, np.array([i]), single_figures(scenarios[i], recovery_start_s=float(start[i]),
                                                     recovery_threshold_rad_s=spec.metrics.recovery_threshold_rad_s,
                                                     recovery_hold_s=spec.metrics.recovery_hold_s))
    table: Table = {"case": np.asarray(cases, dtype=np.int64)}
    for axis, values in spec.columns.items():
        table[axis] = values[cases]
    table.update({name: figures[name] for name in FIGURES})
    table["within_bounds"] = figures["max_error_rad_s"] <= spec.metrics.error_bound_rad_s
    for i in range(motors):
        table[f"EFF_{i + 1}"] = figures["effectiveness"][:, i]
    return table


def _put(figures: dict[str, np.ndarray], rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
    """Write ``values`` (each (len(rows), ...)) into ``figures`` at ``rows``; a member with fewer motors than
    the widest vehicle of the campaign leaves its last ``EFF_i`` NaN."""
    for name, value in values.items():
        if name == "effectiveness":
            figures[name][rows, : value.shape[1]] = value
        else:
            figures[name][rows] = value


def batch_figures(result: BatchResult) -> dict[str, np.ndarray]:
    """The table's figures of a batch: :data:`FIGURES` (C,) each and ``effectiveness`` (C, l)."""
    figures = {name: getattr(result, name) for name in FIGURES}
    figures["effectiveness"] = result.effectiveness_estimate
    return figures


def single_figures(scenario: Scenario, *, recovery_start_s: float = math.nan, recovery_threshold_rad_s: float = 0.0,
                   recovery_hold_s: float = 0.0) -> dict[str, np.ndarray]:
    """The figures :func:`mixers.batch.run_batch` gives a member, for one scenario flown alone.

    Any allocator: the scenario's controller is stepped by :func:`companion.simulation.simulate`
    without the live chain (no sample gate or monitor, as in a batch). The figures are defined as
    the batch's (see :class:`mixers.batch.BatchResult`, recovery time :func:`mixers.batch.recovery_times`);
    ``EFF_i`` is the one ``companion simulate`` reports (:func:`companion.trajectory.run_summary`).

    Parameters
    ----------
    scenario : Scenario
    recovery_start_s : float
        Time of the fault the scenario recovers from (s); NaN: no recovery time.
    recovery_threshold_rad_s, recovery_hold_s : float
        As for :func:`mixers.batch.run_batch`.

    Returns
    -------
    dict
        :data:`FIGURES`, each an ndarray of shape (1,), and ``effectiveness`` (1, l).
    """
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller, live_chain=False)
    error = trajectory.error_norm_rad_s
    squared_sum = float(np.sum(error * error))
    above = np.flatnonzero((trajectory.t_s >= recovery_start_s) & ~(error <= recovery_threshold_rad_s))
    last_exceeded = np.array([above[-1] if len(above) else -1])
    estimate = trajectory.effectiveness_estimate(controller.inputs, scenario.frame)
    saturated = trajectory.saturated
    figures = {
        "eta0": controller.allocator.learning_rate,
        "eta0_max": controller.inputs.eta0_max,
        "rms_error_rad_s": math.sqrt(squared_sum / len(error)),
        "final_error_rad_s": error[-1],
        "max_error_rad_s": np.fmax.reduce(error) if math.isfinite(squared_sum) else math.inf,
        "peak_rate_rad_s": np.fmax.reduce(np.linalg.norm(trajectory.x, axis=1)),
        "recovery_time_s": recovery_times(last_exceeded, np.array([recovery_start_s]), rate_hz=scenario.rate_hz,
                                          steps=len(error), hold_s=recovery_hold_s)[0],
        "saturation_count": 0 if saturated is None else int(np.count_nonzero(saturated)),
    }
    single = {name: np.array([value]) for name, value in figures.items()}
    single["effectiveness"] = np.asarray(estimate, dtype=float)[None, :]
    return single


@dataclass(frozen=True, kw_only=True, slots=True)
class CampaignRun:
    cases: int
    computed_cases: int
    wall_s: float
    results: Path

    @property
    def cases_per_s(self) -> float:
        return self.computed_cases / self.wall_s if self.wall_s > 0.0 else 0.0


class Progress:
    """A one-line bar on ``stream`` (redrawn with carriage returns), or nothing when disabled."""

    def __init__(self, total_cases: int, stream: TextIO | None) -> None:
        self._total = total_cases
        self._stream = stream
        self._done = 0
        self._start = time.monotonic()

    def advance(self, cases: int) -> None:
        self._done += cases
        if self._stream is None:
            return
        elapsed = time.monotonic() - self._start
        rate = self._done / elapsed if elapsed > 0 else 0.0
        remaining = (self._total - self._done) / rate if rate > 0 else math.inf
        filled = int(30 * self._done / max(1, self._total))
        self._stream.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {self._done}/{self._total} cases, "
                           f"{rate:.0f} cases/s, {remaining:.0f} s left ")
        if self._done >= self._total:
            self._stream.write("\n")
        self._stream.flush()


def run_campaign(spec: CampaignSpec, out: Path, *, engine: str = "local", workers: int = 1,
                 scheduler: str | None = None, progress: TextIO | None = None) -> CampaignRun:
    """Compute the chunks missing from ``out`` and assemble the results table.

    Raises
    ------
    ConfigError
        ``out`` holds results of a different spec, or the engine is unavailable.
    """
    started = time.perf_counter()
    runner = _engine(engine, scheduler)  # refuse a bad engine before anything is written
    out = Path(out)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    _check_manifest(spec, out)
    suffix = table_suffix()
    chunks = plan_chunks(spec)
    done = {chunk.index for chunk in chunks if _chunk_path(chunk_dir, chunk, suffix).is_file()}
    todo = [chunk for chunk in chunks if chunk.index not in done]
    bar = Progress(sum(len(c.cases) for c in todo), progress)

    def finished(chunk: Chunk, table: Table) -> None:
        write_table(table, _chunk_path(chunk_dir, chunk, suffix))
        bar.advance(len(chunk.cases))

    if todo:
        for chunk, table in runner(spec, todo, workers):
            finished(chunk, table)
    results = out / f"results{suffix}"
    write_table(concatenate([read_chunk(spec, chunk, _chunk_path(chunk_dir, chunk, suffix)) for chunk in chunks]),
                results)
    return CampaignRun(cases=spec.case_count, computed_cases=sum(len(c.cases) for c in todo),
                       wall_s=time.perf_counter() - started, results=results)


def read_chunk(spec: CampaignSpec, chunk: Chunk, path: Path) -> Table:
    """A chunk file's rows, with any case column it lacks filled in from the spec (the ``feedback`` column
    is newer than some chunk files a resumed campaign holds; its values are the spec's, so it is not
    recomputed), in the column order :func:`run_chunk` writes."""
    table = read_table(path)
    missing = [axis for axis in spec.columns if axis not in table]
    if not missing:
        return table
    filled = {"case": table["case"], **{axis: table[axis] if axis in table else spec.columns[axis][chunk.cases]
                                         for axis in spec.columns}}
    return {**filled, **{name: values for name, values in table.items() if name not in filled}}


def _chunk_path(folder: Path, chunk: Chunk, suffix: str) -> Path:
    return folder / f"chunk_{chunk.index:05d}{suffix}"


def _check_manifest(spec: CampaignSpec, out: Path) -> None:
    manifest = out / "campaign.json"
    expected = {"format": MANIFEST_FORMAT, "spec": spec.source, "sha256": spec.digest, "cases": spec.case_count,
                "chunk_size": spec.chunk_size}
    if manifest.is_file():
        try:
            found = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--out '{out}': {manifest.name} is unreadable ({exc}); remove the folder") from exc
        if found.get("sha256") != spec.digest or found.get("chunk_size") != spec.chunk_size:
            raise ConfigError(f"--out '{out}': holds results of another campaign spec ({found.get('spec')!r}, "
                              "or this one before an edit); choose another --out or remove it")
        return
    write_atomic(manifest, json.dumps(expected, indent=2))


Runner = Callable[[CampaignSpec, list[Chunk], int], Iterator[tuple[Chunk, Table]]]


def _engine(name: str, scheduler: str | None) -> Runner:
    if scheduler is not None and name != "dask":
        raise ConfigError(f"--scheduler: only with --engine dask, found --engine {name}")
    if name == "local":
        return _run_local
    if name == "dask":
        return lambda spec, chunks, workers: _run_dask(spec, chunks, workers, scheduler)
    raise ConfigError(f"--engine {name}: not provided; this build distributes with Dask (--engine dask), "
                      "see docs/campaigns.md for why")


def _run_local(spec: CampaignSpec, chunks: list[Chunk], workers: int) -> Iterator[tuple[Chunk, Table]]:
    if workers == 1:
        for chunk in chunks:
            yield chunk, run_chunk(spec, chunk.cases)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_chunk, spec, chunk.cases): chunk for chunk in chunks}
        for future in as_completed(futures):
            yield futures[future], future.result()


def _run_dask(spec: CampaignSpec, chunks: list[Chunk], workers: int,
              scheduler: str | None) -> Iterator[tuple[Chunk, Table]]:
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_as_completed
    except ImportError as exc:
        raise ConfigError("--engine dask: needs dask[distributed] (pip install '.[campaign]')") from exc
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from exc
    try:
        [remote_spec] = client.scatter([spec], broadcast=True)
        futures = {client.submit(run_chunk, remote_spec, chunk.cases, key=f"{spec.digest[:12]}-chunk-{chunk.index}",
                                 pure=False): chunk for chunk in chunks}
        for future in dask_as_completed(list(futures)):
            yield futures[future], future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def progress_stream(force: bool | None) -> TextIO | None:
    """stderr when it is a terminal (or when forced)."""
    if force is None:
        return sys.stderr if sys.stderr.isatty() else None
    return sys.stderr if force else None
