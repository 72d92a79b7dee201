"""Design tools against the paper's printed values, eqs. (19)-(24) and (29)."""

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from mixers.design import (
    check_effectiveness,
    check_effectiveness_matrix,
    check_learning_rate,
    discrete_reference_model,
    feedback_gains,
    learning_rate_bound,
    lyapunov_P,
    m_star,
    make_design,
    plant_matrices,
    worst_case_envelope,
)
from mixers.errors import DesignError
from mixers.geometry import effectiveness_matrix, load_frame

PAPER_A_C = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])
# Eq. (22), printed to 4 decimals.
PAPER_A_R = np.array([[0.9323, -0.1890, 0.0], [0.1890, 0.9323, 0.0], [0.0, 0.0, 0.9900]])
PAPER_B_R = np.array([[0.0677, 0.1890, 0.0], [-0.1890, 0.0677, 0.0], [0.0, 0.0, 0.0100]])
# Eqs. (23) and (24), printed to 4 decimals.
PAPER_K = np.array([[6.7732, 18.8980, 0.0], [-18.8980, 6.7732, 0.0], [0.0, 0.0, 1.3930]])
R_DEG = np.deg2rad([5.0, 5.0, 5.0])


@pytest.fixture(scope="module")
def paper_design():
    frame = load_frame("paper_hexacopter")
    return make_design(
        M=effectiveness_matrix(frame), inertia_kg_m2=frame.inertia_kg_m2, period_s=0.1,
        continuous_A=PAPER_A_C, R=np.eye(3), reference_r=np.tile(R_DEG, (600, 1)),
    )


def test_plant_matches_eq_20(paper_design):
    # B = diag(dt/Ixx, dt/Iyy, dt/Izz); the paper prints 0.0071 for 0.1/14.
    assert_allclose(paper_design.A, np.eye(3), rtol=0, atol=0)
    assert_allclose(np.diag(paper_design.B), [0.01, 0.01, 0.1 / 14.0], rtol=1e-15)
    assert_allclose(paper_design.B[2, 2], 0.0071, atol=5e-5)


def test_reference_model_matches_eq_22(paper_design):
    # Printed to 4 decimals: half a unit in the last place.
    assert_allclose(paper_design.A_r, PAPER_A_R, rtol=0, atol=5e-5)
    assert_allclose(paper_design.B_r, PAPER_B_R, rtol=0, atol=5e-5)


def test_gains_match_eqs_23_24(paper_design):
    # (23), (24) print 4 decimals: equal to within half a unit of the last digit (measured 2.3e-5).
    assert_allclose(paper_design.K1, PAPER_K, rtol=0, atol=5e-5)
    assert_allclose(paper_design.K2, PAPER_K, rtol=0, atol=5e-5)
    # And the defining identities hold to rounding.
    assert_allclose(paper_design.A - paper_design.B @ paper_design.K1, paper_design.A_r, atol=1e-14)
    assert_allclose(paper_design.B @ paper_design.K2, paper_design.B_r, atol=1e-14)


def test_lyapunov_P(paper_design):
    P, A_r = paper_design.P, paper_design.A_r
    # Residual of the defining equation A_r^T P A_r - P + R = 0.
    assert_allclose(A_r.T @ P @ A_r - P + np.eye(3), 0.0, atol=1e-12)
    assert_allclose(P, P.T, atol=0)
    assert np.linalg.eigvalsh(P).min() > 0
    # docs/reference.md section 1: P = diag(10.5083, 10.5083, 50.5017).
    assert_allclose(P, np.diag([10.5083, 10.5083, 50.5017]), atol=5e-5)


def test_m_star_and_eta0_bound_match_paper(paper_design):
    # docs/reference.md section 1 conventions: r* = 0.151150, x_r* = 0.182673, m* = 124.764.
    assert_allclose(paper_design.r_star, 0.151150, rtol=1e-5)
    assert_allclose(paper_design.x_r_star, 0.182673, rtol=1e-5)
    assert_allclose(paper_design.m_star, 124.764, rtol=1e-5)
    # The paper's eta0 = 8.3585e5 "is its maximum bound set by (19)": within 0.5 %.
    assert_allclose(paper_design.eta0_max, 8.3585e5, rtol=5e-3)
    # ... and 0.11 % below it, as recomputed independently (8.349e5).
    assert_allclose(paper_design.eta0_max, 8.349e5, rtol=2e-4)
    assert paper_design.eta0_max < 8.3585e5


def test_m_star_formula_by_hand():
    K1 = np.diag([2.0, 3.0, 1.0])
    K2 = np.diag([1.0, 1.0, 4.0])
    P = np.diag([4.0, 9.0, 16.0])
    # ||K1^T K1|| = 9, ||K1^T K2|| = 4, ||K2^T K2|| = 16, lambda_min(P) = 4.
    r, xr = 0.5, 2.0
    expected = 9 / 4 + (9 * xr + 4 * r) / 2 + 9 * xr**2 + 16 * r**2 + 2 * xr * r * 4
    assert_allclose(m_star(K1, K2, P, r, xr), expected, rtol=1e-14)
    M = np.array([[1.0, 0.0, 1.0], [0.0, 2.0, 0.0]])
    # lambda_max(M M^T) = 4.
    assert_allclose(learning_rate_bound(M, 3.0), 2.0 / (4.0 * 3.0), rtol=1e-14)


def test_worst_case_envelope_bounds_any_command(paper_design):
    bound = worst_case_envelope(paper_design.A_r, paper_design.B_r, 1.0)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(20):
        x = np.zeros(3)
        for _ in range(300):
            r = rng.normal(size=3)
            x = paper_design.A_r @ x + paper_design.B_r @ (r / np.linalg.norm(r))
            worst = max(worst, np.linalg.norm(x))
    assert worst <= bound


def test_zoh_is_expm():
    A_r = discrete_reference_model(PAPER_A_C, 0.1)
    assert_allclose(A_r, scipy.linalg.expm(0.1 * PAPER_A_C), rtol=1e-15)


# --- every validation error names what is wrong -------------------------------------------

def test_M_not_full_row_rank():
    M = np.array([[1.0, 1.0, 0.0, 0.0], [2.0, 2.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    with pytest.raises(DesignError, match=r"M: not full row rank \(rank 2, need 3\)"):
        check_effectiveness_matrix(M)


def test_M_more_rows_than_columns():
    with pytest.raises(DesignError, match=r"M: expected n <= l .* found 3 x 2"):
        check_effectiveness_matrix(np.ones((3, 2)))


def test_M_non_finite():
    M = np.eye(3, 6)
    M[1, 4] = np.nan
    with pytest.raises(DesignError, match="M: contains non-finite"):
        check_effectiveness_matrix(M)


def test_B_singular():
    with pytest.raises(DesignError, match="B: singular"):
        feedback_gains(np.eye(3), np.diag([1.0, 0.0, 1.0]), 0.5 * np.eye(3))


def test_A_r_not_schur():
    with pytest.raises(DesignError, match=r"A_r: not Schur \(spectral radius 1.10517"):
        discrete_reference_model(np.diag([-0.5, 1.0, -0.1]), 0.1)


def test_eta0_at_or_above_bound_refused_unless_overridden():
    bound_message = r"eta0: 835850 is at or above the learning-rate bound \(19\) eta0_max = 834909"
    with pytest.raises(DesignError, match=bound_message):
        check_learning_rate(8.3585e5, 834909.17)
    with pytest.raises(DesignError, match="at or above"):
        check_learning_rate(834909.17, 834909.17)
    check_learning_rate(8.3585e5, 834909.17, override=True)
    check_learning_rate(8.3e5, 834909.17)
    # Even an override does not admit a learning rate far beyond the bound (e.g. the paper's eta0
    # with a 10x larger command envelope).
    with pytest.raises(DesignError, match=r"eta0: 835850 is 85.5 times the learning-rate bound .* at most 1.01 times"):
        check_learning_rate(8.3585e5, 9777.0, override=True)
    with pytest.raises(DesignError, match="eta0: learning rate must be a finite number > 0, found nan"):
        check_learning_rate(float("nan"), 1.0)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ([1, 0.8, 0.0, 0.9, 1, 0.9], r"effectiveness\[2\] \(motor 3\): 0.0 is outside \(0, 1\]"),
        ([1, 0.8, 1.2, 0.9, 1, 0.9], r"effectiveness\[2\] \(motor 3\): 1.2 is outside \(0, 1\]"),
        ([1, 0.8, -0.1, 0.9, 1, 0.9], r"outside \(0, 1\]"),
        ([1, 1, 1, 1, 1], "has 5 entries, the frame has 6 motors"),
        ([1, 1, np.inf, 1, 1, 1], "non-finite"),
    ],
)
def test_lambda_entries(values, message):
    with pytest.raises(DesignError, match=message):
        check_effectiveness(np.array(values, dtype=float), 6)


def test_shape_mismatches():
    frame = load_frame("paper_hexacopter")
    M = effectiveness_matrix(frame)
    with pytest.raises(DesignError, match=r"reference_model.continuous_A: expected a square matrix"):
        make_design(M=M, inertia_kg_m2=frame.inertia_kg_m2, period_s=0.1, continuous_A=np.ones((3, 2)),
                    R=np.eye(3), r_star=0.1)
    with pytest.raises(DesignError, match=r"M: has 2 rows, the plant has 3 states"):
        make_design(M=M[:2], inertia_kg_m2=frame.inertia_kg_m2, period_s=0.1, continuous_A=PAPER_A_C,
                    R=np.eye(3), r_star=0.1)
    with pytest.raises(DesignError, match=r"R: expected shape 3 x 3, found 2 x 2"):
        lyapunov_P(np.eye(3) * 0.5, np.eye(2))
    with pytest.raises(DesignError, match="R: must be positive definite"):
        lyapunov_P(np.eye(3) * 0.5, -np.eye(3))
    with pytest.raises(DesignError, match=r"period_s: must be a finite number > 0, found 0.0"):
        plant_matrices(np.eye(3), 0.0)
    with pytest.raises(DesignError, match="inertia_kg_m2: contains non-finite"):
        plant_matrices(np.diag([1.0, np.nan, 1.0]), 0.1)
