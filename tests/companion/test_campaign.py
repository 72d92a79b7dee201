"""companion campaign: spec validation, case files, engines and resume."""

import json
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.campaign.results import read_table
from companion.campaign.runner import plan_chunks, run_campaign
from companion.campaign.spec import load_campaign
from companion.cli import main
from mixers.errors import ConfigError

SPEC = Path(__file__).parents[1] / "data" / "campaigns" / "mixed.yaml"
THRUST_SPEC = SPEC.with_name("thrust.yaml")
METRICS = ("rms_error_rad_s", "final_error_rad_s", "max_error_rad_s", "peak_rate_rad_s", "recovery_time_s",
           "saturation_count", "within_bounds", "EFF_1", "EFF_6")


def assert_tables_identical(a, b):
    assert list(a) == list(b)
    for name in a:
        if a[name].dtype.kind == "f":
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)  # NaN equals NaN here
        else:
            assert a[name].tolist() == b[name].tolist(), name


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    run = run_campaign(load_campaign(SPEC), out)
    return run, read_table(run.results)


def test_table_has_a_column_per_swept_input_and_the_metrics(local_run):
    run, table = local_run
    spec = load_campaign(SPEC)
    assert run.cases == 16 == len(table["case"])
    assert table["case"].tolist() == list(range(16))
    for axis in spec.swept:
        assert axis in table
    for name in METRICS:
        assert name in table
    # Grid order: model slowest, then allocator, then the 4 random draws.
    assert table["model"].tolist() == ["linear"] * 8 + ["rigid_body"] * 8
    assert table["allocator"].tolist()[:8] == ["adaptive"] * 4 + ["pseudo_inverse"] * 4
    assert np.all(table["eta0"][table["allocator"] == "pseudo_inverse"] == 0.0)
    fraction = table["eta0"] / table["eta0_max"]
    adaptive = table["allocator"] == "adaptive"
    np.testing.assert_allclose(fraction[adaptive], table["eta0_fraction"][adaptive], rtol=1e-12)


@pytest.fixture(scope="module")
def tables(local_run, tmp_path_factory):
    thrust = read_table(run_campaign(load_campaign(THRUST_SPEC), tmp_path_factory.mktemp("thrust")).results)
    return {"mixed": (SPEC, local_run[1]), "thrust": (THRUST_SPEC, thrust)}


@pytest.mark.parametrize(("spec_name", "case"), [("mixed", 1), ("mixed", 6), ("mixed", 9), ("mixed", 15),
                                                 ("thrust", 2), ("thrust", 13)])
def test_case_file_simulates_to_the_row(tables, tmp_path, capsys, spec_name, case):
    spec_file, table = tables[spec_name]
    scenario_file = tmp_path / f"case{case}.yaml"
    assert main(["campaign", str(spec_file), "--case", str(case), "--scenario-out", str(scenario_file)]) == 0
    capsys.readouterr()
    assert main(["simulate", str(scenario_file), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["model"] == table["model"][case]
    # Same figures to 1e-12 (the batch/single agreement; measured 1e-15).
    assert figures["rms_error_rad_s"] == pytest.approx(table["rms_error_rad_s"][case], rel=1e-12)
    assert figures["final_error_rad_s"] == pytest.approx(table["final_error_rad_s"][case], rel=1e-12)
    assert figures["max_error_rad_s"] == pytest.approx(table["max_error_rad_s"][case], rel=1e-12)
    assert figures["axes"] == table["allocation_axes"][case]
    assert figures["allocator"] == table["allocator"][case]
    # EFF_i: the same estimator on the same theta_hat; the thrust form's window means are summed in
    # another order (1e-16 relative), so 1e-9.
    eff = [table[f"EFF_{i + 1}"][case] for i in range(6)]
    np.testing.assert_allclose(eff, figures["effectiveness_estimate"], rtol=0, atol=1e-9)


def test_json_contract(tmp_path, capsys):
    assert main(["campaign", str(SPEC), "--out", str(tmp_path / "o"), "--json", "--no-plots"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cases"] == 16
    assert summary["wall_s"] > 0 and summary["cases_per_s"] == pytest.approx(16 / summary["wall_s"])
    assert Path(summary["results"]).is_file()


def test_resume_recomputes_only_missing_chunks(local_run, tmp_path):
    _, table = local_run
    out = tmp_path / "resume"
    spec = load_campaign(SPEC)
    first = run_campaign(spec, out)
    assert first.computed_cases == 16
    chunk_files = sorted((out / "chunks").iterdir())
    assert len(chunk_files) == len(plan_chunks(spec)) == 4
    chunk_files[2].unlink()
    kept = chunk_files[0].stat().st_mtime_ns
    again = run_campaign(spec, out)
    assert again.computed_cases == len(plan_chunks(spec)[2].cases) == 5  # chunks of 5 within each model: 5, 3, 5, 3
    assert chunk_files[0].stat().st_mtime_ns == kept
    assert_tables_identical(read_table(again.results), table)
    assert run_campaign(spec, out).computed_cases == 0


def test_resume_refuses_another_spec(tmp_path):
    out = tmp_path / "o"
    run_campaign(load_campaign(SPEC), out, engine="local")
    edited = tmp_path / "edited.yaml"
    edited.write_text(SPEC.read_text().replace("count: 4", "count: 3"))
    with pytest.raises(ConfigError, match="another campaign spec"):
        run_campaign(load_campaign(edited), out)


@pytest.mark.parametrize(("edit", "message"), [
    (("fault_motor: {integers: [1, 6]}", "fault_motor: {integers: [1, 7]}"), "fault_motor 7 does not exist"),
    (("count: 4", "count: 0"), r"random.count: must be >= 1, found 0"),
    (("allocator: [adaptive, pseudo_inverse]", "allocator: [adaptive, magic]"),
     r"grid.allocator\[1\]: 'magic' is not one of adaptive, pseudo_inverse"),
    (("eta0_fraction: {uniform: [0.05, 0.99]}", "eta0_fraction: {uniform: [0.05, 1.5]}"),
     r"eta0_fraction.uniform\[1\]: must be < 1.0, found 1.5"),
    (("chunk_size: 5", "chunk_size: 5\ncolour: red"), "unknown key 'colour'"),
    (("  model: [linear, rigid_body]", "  modell: [linear, rigid_body]"), "grid: unknown key 'modell'"),
])
def test_bad_spec_exits_2_naming_the_key(tmp_path, capsys, edit, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SPEC.read_text().replace(*edit))
    assert main(["campaign", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    assert re.search(message, err), err
    assert "Traceback" not in err
    assert not (tmp_path / "o" / "results.parquet").exists()


def test_case_out_of_range(tmp_path, capsys):
    assert main(["campaign", str(SPEC), "--case", "16", "--scenario-out", str(tmp_path / "c.yaml")]) == 2
    assert "--case: 16 is outside 0..15" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_local_workers_and_dask_cluster_give_the_same_table(local_run, tmp_path):
    """Separate worker processes (a local pool; a Dask LocalCluster on loopback): identical rows."""
    _, table = local_run
    spec = load_campaign(SPEC)
    pool = run_campaign(spec, tmp_path / "pool", engine="local", workers=2)
    assert_tables_identical(read_table(pool.results), table)
    dask = run_campaign(spec, tmp_path / "dask", engine="dask", workers=2)
    assert dask.computed_cases == 16
    assert_tables_identical(read_table(dask.results), table)
    shutil.rmtree(tmp_path / "dask")


def _wait_for_line(process, marker, timeout_s):
    """The first stderr line of ``process`` containing ``marker`` (read on a thread, bounded wait)."""
    lines = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in process.stderr], daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=remaining)
        except queue.Empty:
            break
        if marker in line:
            return line
    raise AssertionError(f"no '{marker}' from {process.args[:2]} within {timeout_s} s")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_campaign_on_a_dask_cluster_by_scheduler_address(local_run, tmp_path, capsys):
    """`dask scheduler` and `dask worker` as separate processes on loopback; the CLI connects by address."""
    _, table = local_run
    bin_dir = Path(sys.executable).parent
    scheduler = subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard"], stderr=subprocess.PIPE, text=True)
    worker = None
    try:
        line = _wait_for_line(scheduler, "Scheduler at:", 60)
        address = line.split("Scheduler at:")[1].strip()
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(bin_dir / "dask"), "worker", address, "--nworkers", "2", "--nthreads", "1",
                                   "--no-dashboard", "--host", "127.0.0.1"], stderr=subprocess.DEVNULL)
        out = tmp_path / "cluster"
        assert main(["campaign", str(SPEC), "--out", str(out), "--engine", "dask", "--scheduler", address,
                     "--json", "--no-plots"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["cases"] == 16
        assert_tables_identical(read_table(Path(summary["results"])), table)
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.terminate()
                process.wait(timeout=30)
        scheduler.stderr.close()


def test_summary_and_plots(local_run, tmp_path, capsys):
    _, table = local_run
    out = tmp_path / "o"
    shutil.copytree(local_run[0].results.parent, out)  # a finished campaign: nothing is recomputed
    assert main(["campaign", str(SPEC), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    header, _rule, *rows = printed.splitlines()
    assert header.split()[:4] == ["vehicle", "model", "axes", "allocator"]
    # 2 models x 2 allocators, 4 cases each; the adaptive linear row's median RMS is the table's.
    assert [row.split()[:5] for row in rows[:4]] == [
        ["hex_x", "linear", "moments", "adaptive", "4"], ["hex_x", "linear", "moments", "pseudo_inverse", "4"],
        ["hex_x", "rigid_body", "moments", "adaptive", "4"], ["hex_x", "rigid_body", "moments", "pseudo_inverse", "4"]]
    adaptive_linear = (table["model"] == "linear") & (table["allocator"] == "adaptive")
    assert float(rows[0].split()[5]) == pytest.approx(np.median(table["rms_error_rad_s"][adaptive_linear]), rel=1e-3)
    assert "16 cases (0 computed now)" in printed
    plots = sorted(p.name for p in (out / "plots").iterdir())
    assert plots == ["failure_boundary.png", "heatmap.png", "recovery.png"]
    for name in plots:
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_engine_ray_is_refused_before_anything_is_written(tmp_path, capsys):
    assert main(["campaign", str(SPEC), "--engine", "ray", "--out", str(tmp_path / "o")]) == 2
    assert "--engine ray: not provided; this build distributes with Dask" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_csv_table_when_pyarrow_is_absent(local_run, tmp_path, monkeypatch):
    """The CSV fallback holds the same values as the Parquet table (floats written with repr)."""
    from companion.campaign import runner

    monkeypatch.setattr(runner, "table_suffix", lambda: ".csv")
    run = run_campaign(load_campaign(SPEC), tmp_path / "csv")
    assert run.results.name == "results.csv"
    assert sorted(p.suffix for p in (tmp_path / "csv" / "chunks").iterdir()) == [".csv"] * 4
    assert_tables_identical(read_table(run.results), local_run[1])


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_killed_campaign_resumes_without_recomputing_finished_chunks(tmp_path):
    """A campaign process killed after its first chunk: the rerun computes only the rest."""
    # Runs 4x longer than SPEC's, so that the kill lands while later chunks are still running.
    spec_file = tmp_path / "long.yaml"
    spec_file.write_text(SPEC.read_text().replace("duration_s: 4", "duration_s: 16"))
    spec = load_campaign(spec_file)
    out = tmp_path / "killed"
    companion = Path(sys.executable).with_name("companion")
    process = subprocess.Popen([str(companion), "campaign", str(spec_file), "--out", str(out), "--progress",
                                "--no-plots"], stderr=subprocess.PIPE)
    try:
        progress = b""
        deadline = time.monotonic() + 90
        while b"cases/s" not in progress and time.monotonic() < deadline:  # the bar after the first chunk
            data = process.stderr.read1(4096)
            if not data:
                break
            progress += data
        assert b"cases/s" in progress, progress
        process.kill()
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
        process.stderr.close()
    finished = len(list((out / "chunks").glob("chunk_*.parquet")))
    assert 1 <= finished < 4
    assert not (out / "results.parquet").exists() or finished == 4
    again = run_campaign(spec, out)
    assert again.computed_cases == 16 - sum(len(c.cases) for c in plan_chunks(spec)[:finished])
    uninterrupted = run_campaign(spec, tmp_path / "uninterrupted")
    assert_tables_identical(read_table(again.results), read_table(uninterrupted.results))
