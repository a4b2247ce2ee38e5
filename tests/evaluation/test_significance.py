"""Welch's t-test against hand-checked figures."""

from __future__ import annotations

import math

import pytest

from hybrid_torchrl.evaluation.significance import student_t_sf, welch_t_test


def _sf_by_integration(t: float, df: float) -> float:
    # The Student-t density integrated numerically from t to far in the tail.
    def pdf(x: float) -> float:
        log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
        return math.exp(log_c) * (1 + x * x / df) ** (-(df + 1) / 2)

    h = 1e-3
    return sum(pdf(t + (i + 0.5) * h) * h for i in range(int(400 / h)))


@pytest.mark.parametrize(("t", "df"), [(2.0, 10.0), (2.46, 24.9), (0.7, 3.3), (-1.3, 7.0)])
def test_t_survival_matches_the_integrated_density(t, df):
    expected = _sf_by_integration(t, df) if t > 0 else 1 - _sf_by_integration(-t, df)
    assert student_t_sf(t, df) == pytest.approx(expected, abs=2e-5)


def test_known_values():
    assert student_t_sf(1.0, 1.0) == pytest.approx(0.25)  # Cauchy: atan
    assert student_t_sf(0.0, 5.0) == 0.5
    assert student_t_sf(2.0, 10.0) == pytest.approx(0.036694, abs=1e-6)  # tables: 0.0367


def test_welch_matches_the_textbook_example():
    # Welch's t-test example 1 (unequal variances, equal sizes): t = -2.46, df = 24.99.
    a = [27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7, 21.4]
    b = [27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5, 24.4]
    test = welch_t_test(a, b)
    assert test.t == pytest.approx(-2.4554, abs=1e-4)
    assert test.df == pytest.approx(24.9885, abs=1e-3)
    assert 1 - test.p_greater == pytest.approx(0.0107, abs=1e-4)  # two-sided 0.021
    assert welch_t_test(b, a).p_greater == pytest.approx(1 - test.p_greater)


def test_degenerate_and_bad_samples():
    assert welch_t_test([3.0, 3.0], [1.0, 1.0]).p_greater == 0.0
    assert welch_t_test([1.0, 1.0], [1.0, 1.0]).p_greater == 0.5
    with pytest.raises(ValueError, match="at least 2 values, got 1 and 3"):
        welch_t_test([1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="df must be > 0"):
        student_t_sf(1.0, 0.0)
