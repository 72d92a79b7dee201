"""`companion identify` on real flights: CrazyPAD's Crazyflie 2.1 E8 with a cut motor-3 propeller.

Which flights are baselines and which are tested is fixed here, for every file alike: the baseline
is the unit's first healthy flight (`normal_flight__E8_log00`, the earliest commit of the dataset);
the tested flights are the nine cut flights and the two other healthy flights of the same session
(logs 01 and 02). `normal_flight__E8_log03`, from a later session, is not a test case: against log 00
it reads M3 at 0.938 and M4 at 0.923 (docs/identify.md, "Session drift"), as low as the 1.5 mm cut.
"""

import functools
import gzip
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.identify import identify_logs
from mixers.geometry import load_frame

DATA = Path(__file__).resolve().parents[1] / "data" / "crazypad"
MAP = DATA / "crazypad.map.yaml"
BASELINE = DATA / "normal_flight__E8_log00.csv.gz"
CUTS = {1.5: "cut_propeller_M3_1.5mm_1.5mm_44mm", 2.5: "cut_propeller_M3_2.5mm_2.5mm_42mm",
        4.0: "cut_propeller_M3_4mm_4mm_39mm"}
# Motor 3's effectiveness against the baseline, measured per flight (logs 00, 01, 02) by
# `companion identify LOG --baseline normal_flight__E8_log00.csv.gz --frame crazyflie21 --map ...`.
MEASURED_M3 = {1.5: [0.925, 0.914, 0.944], 2.5: [0.827, 0.835, 0.833], 4.0: [0.763, 0.778, 0.776]}


def _flight(case: str, log: int) -> Path:
    return DATA / f"{case}__E8_log{log:02d}.csv.gz"


@functools.cache
def _against_baseline(case: str, log: int):
    """The report of flight ``log`` of ``case`` against the baseline (each is read once per session)."""
    return identify_logs(_flight(case, log), load_frame("crazyflie21"), baseline=BASELINE, map_path=MAP)


@pytest.fixture(scope="module")
def frame():
    return load_frame("crazyflie21")


def test_shipped_logs_are_the_originals():
    """Each .csv.gz decompresses to the CSV whose sha256 the conversion's manifest gives."""
    rows = (DATA / "manifest.csv").read_text(encoding="utf-8").splitlines()
    header = rows[0].split(",")
    name, digest = header.index("file"), header.index("sha256")
    checked = 0
    for row in rows[1:]:
        cells = row.split(",")
        data = gzip.decompress((DATA / f"{cells[name]}.gz").read_bytes())
        assert hashlib.sha256(data).hexdigest() == cells[digest], cells[name]
        checked += 1
    assert checked == 13


@pytest.mark.timeout(120)
@pytest.mark.parametrize("size", sorted(CUTS))
def test_each_cut_flight_names_motor_3(size):
    for log, measured in enumerate(MEASURED_M3[size]):
        report = _against_baseline(CUTS[size], log)
        assert report.weakest_motor == 3, (size, log, report.effectiveness)
        # 0.005: the three decimals the figures are quoted with, plus float differences between BLAS builds.
        assert_allclose(report.effectiveness[2], measured, rtol=0, atol=0.005)
        # The other motors stay within 6 % of the baseline (measured: 0.959 .. 1.129, M2 the highest).
        assert np.all(np.delete(report.effectiveness, 2) > 0.95)


@pytest.mark.timeout(120)
def test_the_estimate_falls_with_the_cut():
    by_size = {size: [_against_baseline(case, log).effectiveness[2] for log in range(3)] for size, case in CUTS.items()}
    # Every flight of a smaller cut above every flight of a larger one (measured gaps 0.079 and 0.049).
    assert min(by_size[1.5]) > max(by_size[2.5])
    assert min(by_size[2.5]) > max(by_size[4.0])


@pytest.mark.timeout(120)
@pytest.mark.parametrize("log", [1, 2])
def test_healthy_against_healthy_names_no_motor(log):
    report = _against_baseline("normal_flight", log)
    assert report.weakest_motor is None, report.effectiveness
    # Measured: 0.996 .. 1.022 (log 01), 0.998 .. 1.013 (log 02); the rule needs a deficit above 0.05.
    assert_allclose(report.effectiveness, 1.0, rtol=0, atol=0.03)


@pytest.mark.timeout(120)
def test_without_a_baseline_the_healthy_asymmetry_reads_as_loss(frame):
    """Against the nominal model the healthy flight's CG offset and yaw trim make every motor look weak
    (measured 0.613 .. 0.745: the deck mass is not in the frame, and M3 carries 1.10 of the mean load)."""
    report = identify_logs(BASELINE, frame, map_path=MAP)
    assert np.all(report.effectiveness < 0.8)
    assert report.weakest_motor == 3


@pytest.mark.timeout(120)
def test_cli_json_contract(run_cli, tmp_path):
    plot = tmp_path / "identify.png"
    result = run_cli("companion", "identify", str(_flight(CUTS[4.0], 0)), "--baseline", str(BASELINE),
                     "--frame", "crazyflie21", "--map", str(MAP), "--json", "--plot", str(plot))
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert {"effectiveness", "uncertainty", "weakest_motor", "samples_used"} <= set(data)
    assert len(data["effectiveness"]) == len(data["uncertainty"]) == 4
    assert data["weakest_motor"] == 3
    # Measured 1279 learnt steps: airborne 15.8 s at 101.2 Hz less clipped samples and the edges.
    assert 1200 < data["samples_used"] < 1400
    assert plot.stat().st_size > 10_000


def test_cli_text_says_no_motor_stands_out(run_cli):
    result = run_cli("companion", "identify", str(_flight("normal_flight", 1)), "--baseline", str(BASELINE),
                     "--frame", "crazyflie21", "--map", str(MAP))
    assert result.returncode == 0, result.stderr
    assert "no motor stands out" in result.stdout

