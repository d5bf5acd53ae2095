"""The one mean_ci: t intervals, and what one sample gives."""

from __future__ import annotations

import math

import pytest

from desim.stats import ci_text, mean_ci


def test_t_interval_of_a_known_sample():
    mean, half = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert mean == pytest.approx(2.5)
    assert half == pytest.approx(3.182446 * 1.2909944 / 2.0, rel=1e-6)  # t(0.975, 3) s / sqrt n
    assert mean_ci([5.0, 5.0]) == (5.0, 0.0)
    assert ci_text(2.5, half) == "2.50 ± 2.05"


def test_one_sample_has_no_interval_and_says_so():
    mean, half = mean_ci([69.44])
    assert mean == 69.44 and math.isnan(half)
    assert ci_text(mean, half) == "69.44 (n = 1)"
    assert "± 0.00" not in ci_text(mean, half)


def test_no_sample():
    mean, half = mean_ci([])
    assert math.isnan(mean) and math.isnan(half)
    assert ci_text(mean, half) == "n/a"
    assert ci_text(1.0, 0.5, digits=1, pm="+-") == "1.0 +- 0.5"
