"""Sample sizes, samplers, intervals, FIT and SIL on hand-computed cases."""

import numpy as np
import pytest
from scipy import stats

from cefsim.analysis.fit import fit_rate, fit_summary, sil_level
from cefsim.analysis.sampling import (
    group_sample_sizes,
    leveugle_n,
    normal_quantile,
    sample_without_replacement,
    stream_rng,
)
from cefsim.analysis.stats import effective_size, mover_interval, wilson_interval
from cefsim.errors import ParameterError


def test_leveugle_hand_computed():
    # t = 1.959964, t²p(1-p) = 0.960365, e²(N-1) = 0.9999 → n = 1e4 / 2.041166
    assert leveugle_n(10_000, 0.95, 0.01) == pytest.approx(4899.16, abs=0.05)
    assert normal_quantile(0.95) == pytest.approx(1.959964, abs=1e-6)
    # a pilot estimate p = 0.1 shrinks n: t²·0.09 = 0.345731 → n = 1e4/(1 + 0.9999/0.345731)
    assert leveugle_n(10_000, 0.95, 0.01, p=0.1) == pytest.approx(10_000 / (1 + 0.9999 / 0.345731), rel=1e-5)
    # tends to t²p(1-p)/e² for a huge population: 1.959964² · 0.25 / 0.025² = 1536.58
    assert leveugle_n(10**12, 0.95, 0.025) == pytest.approx(1536.58, abs=0.01)
    assert leveugle_n(0, 0.95, 0.025) == 0.0
    with pytest.raises(ParameterError, match="error_margin"):
        leveugle_n(100, 0.95, 0.0)


def test_group_sample_sizes_policies():
    cef = np.array([0, 3, 9])
    bits = np.array([10**9, 500, 40_000])
    per_group = group_sample_sizes(cef, bits, confidence=0.95, error_margin=0.025)
    # 500/(1 + 0.000625·499/0.960365) = 377.4; 40000/(1 + 0.000625·39999/0.960365) = 1479.8
    assert per_group.tolist() == [1537, 378, 1480]
    paper = group_sample_sizes(cef, bits, confidence=0.95, error_margin=0.025, m_policy="highest-cef")
    assert paper.tolist() == [1480, 500, 1480]
    assert group_sample_sizes(cef, bits, confidence=0.95, error_margin=0.025, M=700).tolist() == [700, 500, 700]


def test_stream_rng_is_deterministic_and_label_dependent():
    a = stream_rng(3, "phase2", "D1").integers(0, 2**62, 4)
    assert np.array_equal(a, stream_rng(3, "phase2", "D1").integers(0, 2**62, 4))
    assert not np.array_equal(a, stream_rng(3, "phase2", "D2").integers(0, 2**62, 4))


@pytest.mark.parametrize("population, size", [(10**13, 1537), (5000, 300), (200, 120), (7, 7)])
def test_sample_without_replacement(population, size):
    got = sample_without_replacement(np.random.default_rng(1), population, size)
    assert got.size == size and np.all(np.diff(got) > 0) and got.min() >= 0 and got.max() < population
    assert np.array_equal(got, sample_without_replacement(np.random.default_rng(1), population, size))


def test_sampling_is_uniform():
    draws = np.concatenate([sample_without_replacement(np.random.default_rng(s), 1000, 10) for s in range(2000)])
    assert stats.chisquare(np.bincount(draws, minlength=1000)).pvalue > 1e-3


@pytest.mark.parametrize("k, n", [(5, 100), (81, 263), (1, 10)])
def test_wilson_matches_scipy(k, n):
    ref = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
    lo, hi = wilson_interval(np.array([k / n]), np.array([float(n)]), 0.95)
    assert lo[0] == pytest.approx(ref.low, abs=1e-9) and hi[0] == pytest.approx(ref.high, abs=1e-9)


def test_zero_failures_clopper_pearson_and_exact_groups():
    lo, hi = wilson_interval(np.array([0.0, 0.2]), np.array([100.0, np.inf]), 0.95)
    assert lo[0] == 0.0 and hi[0] == pytest.approx(1 - 0.05 ** (1 / 100))  # ≈ 0.0295, rule of three
    assert lo[1] == hi[1] == 0.2
    assert effective_size(np.array([10, 50]), np.array([10, 100])).tolist() == [np.inf, 50 * 99 / 50]


def test_mover_reduces_to_group_interval_and_widens_with_groups():
    est, lo, hi = mover_interval(np.array([1.0]), np.array([0.3]), np.array([0.2]), np.array([0.45]))
    assert (est, lo, hi) == pytest.approx((0.3, 0.2, 0.45))
    est, lo, hi = mover_interval(np.array([0.5, 0.5]), np.array([0.0, 0.2]), np.array([0.0, 0.1]), np.array([0.03, 0.3]))
    assert est == pytest.approx(0.1)
    assert lo == pytest.approx(0.1 - 0.05) and hi == pytest.approx(0.1 + np.hypot(0.015, 0.05))


def test_fit_and_sil_hand_computed():
    # 10 Mb · 0.001 · 20.49 FIT/Mb · 3600 = 737.64 FIT → SIL 2
    assert fit_rate(10 * 2**20, 0.001, 20.49, 3600) == pytest.approx(737.64)
    assert [sil_level(f) for f in (1e5, 10_000, 737.64, 100, 99.9, 10, 0.0)] == [0, 1, 2, 3, 3, 4, 4]
    s = fit_summary(10 * 2**20, {"estimate": 0.001, "ci_low": 0.0005, "ci_high": 0.002}, 20.49, 3600)
    assert s["fit"]["ci_high"] == pytest.approx(1475.28)
    assert s["sil"] == 1 and s["sil_estimate"] == 2


@pytest.mark.parametrize("k, n", [(0, 50), (2, 1067), (40, 100)])
def test_clopper_pearson_matches_scipy(k, n):
    from cefsim.analysis.stats import clopper_pearson

    lo, hi = clopper_pearson(np.array([k]), np.array([n]), 0.95)
    if k == 0:
        assert lo[0] == 0.0 and hi[0] == pytest.approx(1 - 0.05 ** (1 / n))
    else:
        ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        assert lo[0] == pytest.approx(ref.low) and hi[0] == pytest.approx(ref.high)
