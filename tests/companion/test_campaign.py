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

from companion.campaign.plots import heatmap_panels, line_groups
from companion.campaign.results import read_table, summary_rows, write_table
from companion.campaign.runner import plan_chunks, run_campaign
from companion.campaign.spec import load_campaign
from companion.cli import main
from companion.simulation import simulate
from mixers.errors import ConfigError
from mixers.scenario import scenario_from_mapping

SPEC = Path(__file__).parents[1] / "data" / "campaigns" / "mixed.yaml"
THRUST_SPEC = SPEC.with_name("thrust.yaml")
FEEDBACK_SPEC = SPEC.with_name("feedback.yaml")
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
    # No feedback axis: each model's base resolves its own (the linear model the paper's, the rigid body the
    # product default).
    assert table["feedback"].tolist() == ["reference_model"] * 8 + ["indi_on_demand"] * 8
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
     r"grid.allocator\[1\]: 'magic' is not one of adaptive, pseudo_inverse, px4, ardupilot, wls, wls_lms, oracle"),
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
    assert header.split()[:5] == ["vehicle", "model", "axes", "allocator", "feedback"]
    # 2 models x 2 allocators, 4 cases each, each model with the law its base resolves to (no feedback axis);
    # the adaptive linear row's median RMS is the table's.
    assert [row.split()[:6] for row in rows[:4]] == [
        ["hex_x", "linear", "moments", "adaptive", "reference_model", "4"],
        ["hex_x", "linear", "moments", "pseudo_inverse", "reference_model", "4"],
        ["hex_x", "rigid_body", "moments", "adaptive", "indi_on_demand", "4"],
        ["hex_x", "rigid_body", "moments", "pseudo_inverse", "indi_on_demand", "4"]]
    adaptive_linear = (table["model"] == "linear") & (table["allocator"] == "adaptive")
    assert float(rows[0].split()[6]) == pytest.approx(np.median(table["rms_error_rad_s"][adaptive_linear]), rel=1e-3)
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


# --- the feedback axis -------------------------------------------------------------------------------


def test_feedback_axis_sets_the_law_and_only_its_parameters():
    spec = load_campaign(FEEDBACK_SPEC)
    assert spec.columns["feedback"].tolist() == ["reference_model"] * 3 + ["px4_rate"] * 3 + ["indi"] * 3
    assert spec.columns["allocator"].tolist() == ["adaptive", "pseudo_inverse", "px4"] * 3
    for case in range(spec.case_count):
        scenario = spec.scenario(case)
        law = spec.value("feedback", case)
        assert scenario.control.feedback == law
        assert scenario.allocator_name == spec.value("allocator", case)
        # The base's PX4 gain reaches only PX4's law; the case file says the same.
        assert dict(scenario.control.parameters) == ({"MC_ROLLRATE_P": 0.18} if law == "px4_rate" else {})
        case_file = scenario_from_mapping(spec.mapping(case))
        assert case_file.control == scenario.control
    # A chunk holds one law (a batch shares it).
    assert [spec.columns["feedback"][chunk.cases].tolist() for chunk in plan_chunks(spec)] == [
        ["reference_model"] * 3, ["px4_rate"] * 3, ["indi"] * 3]


def test_feedback_column_without_the_axis_is_the_base_law(tmp_path):
    named = tmp_path / "named.yaml"
    named.write_text(FEEDBACK_SPEC.read_text().replace("  feedback: [reference_model, px4_rate, indi]\n", "")
                     .replace("  controller:\n", "  controller:\n    feedback: px4_rate\n"))
    assert load_campaign(named).columns["feedback"].tolist() == ["px4_rate"] * 3
    unnamed = tmp_path / "unnamed.yaml"
    unnamed.write_text(FEEDBACK_SPEC.read_text().replace("  feedback: [reference_model, px4_rate, indi]\n", "")
                       .replace("    parameters: {MC_ROLLRATE_P: 0.18}\n", "    {}\n"))
    spec = load_campaign(unnamed)
    assert spec.columns["feedback"].tolist() == ["indi_on_demand"] * 3  # the rigid body's product default
    assert "controller" not in spec.mapping(0) or "feedback" not in spec.mapping(0)["controller"]


def test_feedback_drawn_by_choice(tmp_path):
    drawn = tmp_path / "drawn.yaml"
    drawn.write_text(FEEDBACK_SPEC.read_text().replace("  feedback: [reference_model, px4_rate, indi]\n", "")
                     .replace("  count: 1\n", "  count: 8\n")
                     .replace("    fault_motor:",
                              "    feedback: {choice: [px4_rate, ardupilot_rate]}\n    fault_motor:"))
    spec = load_campaign(drawn)
    laws = spec.columns["feedback"].tolist()
    assert set(laws) == {"px4_rate", "ardupilot_rate"}
    assert [spec.scenario(case).control.feedback for case in range(spec.case_count)] == laws


@pytest.mark.parametrize(("edit", "message"), [
    (("feedback: [reference_model, px4_rate, indi]", "feedback: [reference_model, pid]"),
     r"grid.feedback\[1\]: 'pid' is not one of reference_model, px4_rate, ardupilot_rate, indi, indi_on_demand"),
    (("feedback: [reference_model, px4_rate, indi]", "feedback: []"), r"grid.feedback: expected at least one value"),
    (("    fault_motor:", "    feedback: {choice: [indi, lqr]}\n    fault_motor:"),
     r"random.axes.feedback.choice\[1\]: 'lqr' is not one of reference_model"),
    (("    fault_motor:", "    feedback: {uniform: [indi, px4_rate]}\n    fault_motor:"),
     r"random.axes.feedback: feedback takes names: use choice, not uniform"),
    (("MC_ROLLRATE_P: 0.18", "ATC_RAT_RLL_P: 0.1"),
     r"base.controller.parameters.ATC_RAT_RLL_P: not a parameter of any swept feedback law "
     r"\(indi, px4_rate, reference_model\)"),
])
def test_bad_feedback_axis_exits_2_naming_the_key(tmp_path, capsys, edit, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text(FEEDBACK_SPEC.read_text().replace(*edit))
    assert main(["campaign", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    assert re.search(message, err), err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def feedback_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("feedback")
    run = run_campaign(load_campaign(FEEDBACK_SPEC), out)
    return run, read_table(run.results)


def test_every_feedback_law_row_equals_its_single_run(feedback_run):
    """Adaptive and pseudo-inverse cases ran as a batch per law, PX4's allocator one case at a time; each row
    equals companion simulate of its case file (the live chain) to the batch/single tolerance."""
    _, table = feedback_run
    spec = load_campaign(FEEDBACK_SPEC)
    assert table["feedback"].tolist() == spec.columns["feedback"].tolist()
    assert table["allocator"].tolist() == spec.columns["allocator"].tolist()
    threshold, hold = spec.metrics.recovery_threshold_rad_s, spec.metrics.recovery_hold_s
    for case in range(spec.case_count):
        scenario = scenario_from_mapping(spec.mapping(case))
        single = simulate(scenario)
        error = single.error_norm_rad_s
        where = f"case {case} ({table['feedback'][case]}, {table['allocator'][case]})"
        assert table["rms_error_rad_s"][case] == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-12), where
        assert table["final_error_rad_s"][case] == pytest.approx(error[-1], rel=1e-12), where
        assert table["max_error_rad_s"][case] == pytest.approx(error.max(), rel=1e-12), where
        assert table["peak_rate_rad_s"][case] == pytest.approx(np.linalg.norm(single.x, axis=1).max(), rel=1e-12)
        assert table["saturation_count"][case] == np.count_nonzero(single.saturated), where
        above = np.flatnonzero((single.t_s >= 0.4) & (error > threshold))
        if len(above) and above[-1] < len(error) - round(hold * scenario.rate_hz):
            assert table["recovery_time_s"][case] == pytest.approx(single.t_s[above[-1] + 1] - 0.4, abs=1e-9), where
        else:
            assert len(above) == 0 or np.isnan(table["recovery_time_s"][case]), where
    # The laws differ (so the axis reached the controller): INDI holds the fault, the others do not.
    rms = {law: np.median(table["rms_error_rad_s"][table["feedback"] == law]) for law in ("indi", "px4_rate")}
    assert rms["indi"] < 0.5 * rms["px4_rate"]


def test_px4_case_file_simulates_to_the_row(feedback_run, tmp_path, capsys):
    """A case flown one at a time (px4_rate with PX4's allocator): `companion simulate` of its case file."""
    _, table = feedback_run
    case = 5
    assert (table["feedback"][case], table["allocator"][case]) == ("px4_rate", "px4")
    scenario_file = tmp_path / "case.yaml"
    assert main(["campaign", str(FEEDBACK_SPEC), "--case", str(case), "--scenario-out", str(scenario_file)]) == 0
    capsys.readouterr()
    assert main(["simulate", str(scenario_file), "--json", "--no-baselines"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert (figures["feedback"], figures["allocator"]) == ("px4_rate", "px4")
    assert figures["eta0"] == table["eta0"][case] == 0.0
    assert figures["eta0_max"] == pytest.approx(table["eta0_max"][case], rel=1e-12)
    assert figures["rms_error_rad_s"] == pytest.approx(table["rms_error_rad_s"][case], rel=1e-12)
    eff = [table[f"EFF_{i + 1}"][case] for i in range(6)]
    np.testing.assert_allclose(eff, figures["effectiveness_estimate"], rtol=0, atol=1e-9)


def test_summary_and_plot_lines_by_feedback(feedback_run, tmp_path, capsys):
    run, table = feedback_run
    rows = summary_rows(table)
    assert [(row["allocator"], row["feedback"], row["cases"]) for row in rows] == [
        (allocator, law, 1) for allocator in ("adaptive", "pseudo_inverse", "px4")
        for law in ("indi", "px4_rate", "reference_model")]
    indi_px4 = (table["feedback"] == "indi") & (table["allocator"] == "px4")
    assert rows[6]["rms_median_rad_s"] == table["rms_error_rad_s"][indi_px4][0]
    assert [panel[3] for panel in heatmap_panels(table)] == ["indi", "px4_rate", "reference_model"]
    lines = line_groups(table, np.ones(len(table["case"]), dtype=bool))
    assert [label for label, _, _ in lines] == [f"hex_x, {allocator}, {law}" for allocator in
                                                ("adaptive", "pseudo_inverse", "px4")
                                                for law in ("indi", "px4_rate", "reference_model")]
    assert all(mask.sum() == 1 for _, _, mask in lines)
    # One law in a panel: the labels do not repeat it.
    one_law = line_groups(table, table["feedback"] == "indi")
    assert [label for label, _, _ in one_law] == ["hex_x, adaptive", "hex_x, pseudo_inverse", "hex_x, px4"]
    out = tmp_path / "o"
    shutil.copytree(run.results.parent, out)
    assert main(["campaign", str(FEEDBACK_SPEC), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[2].split()[:6] == ["hex_x", "rigid_body", "moments_and_thrust", "adaptive", "indi", "1"]
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["failure_boundary.png", "heatmap.png", "recovery.png"]


def test_resume_fills_the_feedback_column_of_older_chunks(local_run, tmp_path):
    """Chunk files written before the feedback column: the rerun computes nothing and the table has it."""
    run, table = local_run
    out = tmp_path / "old"
    shutil.copytree(run.results.parent, out)
    for chunk_file in (out / "chunks").iterdir():
        old = read_table(chunk_file)
        del old["feedback"]
        write_table(old, chunk_file)
    again = run_campaign(load_campaign(SPEC), out)
    assert again.computed_cases == 0
    assert_tables_identical(read_table(again.results), table)
