"""Welch's t-test between two agents' evaluation scores, for the paper's score orderings.

Welch's test compares two means without assuming equal variances:

.. math::

    t = \\frac{\\bar a - \\bar b}{\\sqrt{s_a^2 / n_a + s_b^2 / n_b}}, \\qquad
    \\nu = \\frac{(s_a^2 / n_a + s_b^2 / n_b)^2}
               {\\frac{(s_a^2 / n_a)^2}{n_a - 1} + \\frac{(s_b^2 / n_b)^2}{n_b - 1}}

and the one-sided p-value of "a > b" is the Student-t survival function at ``t`` with ``nu``
degrees of freedom, computed from the regularised incomplete beta function (no SciPy needed).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["WelchTest", "student_t_sf", "welch_t_test"]


@dataclass(frozen=True)
class WelchTest:
    """The result of :func:`welch_t_test` for the claim ``mean(a) > mean(b)``."""

    difference: float
    t: float
    df: float
    p_greater: float
    """One-sided p-value of ``mean(a) > mean(b)``: small when the data support it."""


def _betacf(a: float, b: float, x: float) -> float:
    # Lentz's continued fraction for the incomplete beta function.
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(log_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def student_t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with ``df`` degrees of freedom."""
    if not df > 0:
        raise ValueError(f"df must be > 0, got {df}")
    if math.isinf(t):
        return 0.0 if t > 0 else 1.0
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return tail if t > 0 else 1.0 - tail


def welch_t_test(a: Sequence[float], b: Sequence[float]) -> WelchTest:
    """Welch's t-test of ``mean(a) > mean(b)``.

    Raises:
        ValueError: a sample has fewer than two values.
    """
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"each sample needs at least 2 values, got {len(a)} and {len(b)}")
    mean_a, mean_b = statistics.fmean(a), statistics.fmean(b)
    var_a, var_b = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    difference = mean_a - mean_b
    se2 = var_a + var_b
    if se2 == 0.0:
        if difference == 0.0:
            return WelchTest(0.0, 0.0, math.inf, 0.5)
        t = math.copysign(math.inf, difference)
        return WelchTest(difference, t, math.inf, 0.0 if difference > 0 else 1.0)
    t = difference / math.sqrt(se2)
    df = se2 * se2 / (var_a * var_a / (len(a) - 1) + var_b * var_b / (len(b) - 1))
    return WelchTest(difference, t, df, student_t_sf(t, df))
