"""Sample sizes, samplers, intervals, FIT and SIL on hand-computed cases."""

import math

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


# --- issue 11: margins, design-effect intervals, positions, sequential rounds ----------

from cefsim.analysis.sampling import positions_excluding  # noqa: E402
from cefsim.analysis.sequential import (  # noqa: E402
    CefGroups,
    CefRounds,
    GroupTally,
    RoundConfig,
    UniformRounds,
    fi_run_counts,
    group_positions,
    measured_error,
    next_round,
    paper_m,
    record,
    round_positions,
    uniform_pairs,
)
from cefsim.analysis.stats import design_effective_size, interval_margin  # noqa: E402


def test_interval_margin_relative_and_absolute():
    r = interval_margin(0.01, 0.009, 0.0112, "relative", 0.1)  # half-width 0.0012 > 0.001
    assert not r["met"] and r["half_width"] == pytest.approx(0.0012) and r["ratio"] == pytest.approx(1.2)
    assert interval_margin(0.01, 0.0095, 0.0108, "relative", 0.1)["met"]
    assert interval_margin(0.01, 0.0, 0.03, "absolute", 0.025)["met"]
    zero = interval_margin(0.0, 0.0, 0.001, "relative", 0.1)  # an estimate of 0 never meets a relative margin
    assert not zero["met"] and zero["ratio"] is None
    assert interval_margin(0.0, 0.0, 0.0, "relative", 0.1)["met"]
    with pytest.raises(ParameterError, match="margin"):
        interval_margin(0.1, 0.0, 0.2, "percent", 0.1)


def test_design_effective_size_hand_computed():
    # 4 bits of 1000, fractions 0.1, 0.3, 0.0, 0.2: p = 0.15, s² = 0.05/3, n_eff = 4·999/996
    x = np.array([0.1, 0.3, 0.0, 0.2])
    n_eff_bits = 4 * 999 / 996
    size = design_effective_size(np.array([0.15]), np.array([np.mean(x**2)]), np.array([4]), np.array([1000]), 100)
    assert size[0] == pytest.approx(0.15 * 0.85 / ((0.05 / 3) / n_eff_bits))
    # Bernoulli bits (x ∈ {0, 1}): the bits' size; identical bits: the pairs' size; none seen: bits
    one_zero = design_effective_size(np.array([0.5]), np.array([0.5]), np.array([4]), np.array([1000]), 100)
    assert one_zero[0] == pytest.approx(n_eff_bits)
    same = design_effective_size(np.array([0.2]), np.array([0.04]), np.array([4]), np.array([1000]), 100)
    assert same[0] == pytest.approx(100 * n_eff_bits)
    assert design_effective_size(np.array([0.0]), np.array([0.0]), np.array([9]), np.array([10]), 50)[0] == 9 * 9


def test_positions_excluding_are_new_distinct_and_deterministic():
    taken = np.array([3, 10, 11, 35])
    for population in (40, 10**9):  # enumerated, then by rejection
        a = positions_excluding(np.random.default_rng(4), population, 8, taken)
        assert a.size == 8 and np.all(np.diff(a) > 0) and not np.isin(a, taken).any() and a.max() < population
        assert np.array_equal(a, positions_excluding(np.random.default_rng(4), population, 8, taken))
    assert positions_excluding(np.random.default_rng(0), 6, 2, np.array([0, 1, 2, 3])).tolist() == [4, 5]
    with pytest.raises(ParameterError):
        positions_excluding(np.random.default_rng(0), 6, 3, np.array([0, 1, 2, 3]))


def test_group_positions_round0_is_the_single_shot_draw_and_rounds_are_disjoint():
    cfg = RoundConfig(seed=np.random.SeedSequence(7), label="D2")
    members = np.arange(5, 50_000, 7)
    rng = stream_rng(np.random.SeedSequence(7), "phase2", "cef-aware", "D2", "cef=4")
    single_shot = np.sort(rng.choice(members, size=300, replace=False))
    rounds = group_positions(cfg, 4, members.size, [300, 500, 40])
    assert np.array_equal(members[rounds[0]], single_shot)
    allp = np.concatenate(rounds)
    assert np.unique(allp).size == 840 and allp.max() < members.size
    # a group of 10⁹ bits is never materialized
    big = group_positions(cfg, 1, 10**9, [100, 100])
    assert all(p.size == 100 and p.max() < 10**9 for p in big)


def test_uniform_round0_is_the_single_shot_plan():
    cfg = RoundConfig(seed=3, label="D1", mode="uniform", margin="absolute")
    state = UniformRounds(10**6, 1000, cfg)
    ref = sample_without_replacement(stream_rng(3, "phase2", "uniform", "D1"), 10**9, 1537)
    assert np.array_equal(uniform_pairs(state, 1537), ref)
    later = uniform_pairs(UniformRounds(10**6, 1000, cfg, sizes=(1537,)), 4000)
    assert not np.isin(later, ref).any()
    assert np.array_equal(later, uniform_pairs(UniformRounds(10**6, 1000, cfg, sizes=(1537,)), 4000, ref))


def _tally_of(groups, per_bit_sdc, E, positions):
    h = np.concatenate([np.full(p.size, i) for i, p in enumerate(positions)])
    sdc = np.concatenate([per_bit_sdc[i][p] for i, p in enumerate(positions)])
    return GroupTally.of_bits(h, sdc, E, groups.cef.size)


def test_next_round_allocates_where_the_interval_shrinks_most():
    # two groups of equal size and weight; one is noisy, one always 0 or all-same: Neyman
    # gives the noisy group the new bits
    rng = np.random.default_rng(1)
    E, N = 200, 20_000
    quiet = np.full(N, 20)  # every bit 10 %: no spread
    noisy = np.where(rng.random(N) < 0.1, 200, 0)  # 10 % of bits always, the rest never
    groups = CefGroups([1, 2], [N, N], 2 * N, E)
    cfg = RoundConfig(seed=5, error_margin=0.02, M=100)
    state = CefRounds(groups, cfg)
    sizes = next_round(state)
    assert sizes.tolist() == [100, 100]
    state = record(state, sizes, _tally_of(groups, [quiet, noisy], E, round_positions(state, sizes)))
    more = next_round(state)
    assert more[1] > 5 * max(more[0], 1)
    assert more.sum() <= cfg.growth * 200


def test_highest_cef_round_is_the_papers_m():
    # M from the top group at its measured p with the relative margin, in (bit, env) runs
    E = 10_000
    for p, paper in ((0.00306, 2e6), (0.0298, 2e5), (0.29, 15e3)):
        m = paper_m(10**5, E, p, 0.95, 0.025)
        # by hand: t²(1−p)/(e² p) with e = 0.025, t = 1.959964 (finite-population factor ~1)
        assert m == pytest.approx(1.959964**2 * (1 - p) / (0.025**2 * p), rel=0.03)
        assert m == pytest.approx(paper, rel=0.02)
    groups = CefGroups([0, 3, 9], [50_000, 4000, 900], 100_000, 100)
    cfg = RoundConfig(seed=1, m_policy="highest-cef", error_margin=0.025)
    state = CefRounds(groups, cfg)
    sizes = next_round(state)
    assert sizes.tolist() == group_sample_sizes(groups.cef, groups.population, confidence=0.95,
                                                error_margin=0.025, m_policy="highest-cef").tolist()
    per_bit = [np.zeros(50_000, int), np.full(4000, 1), np.full(900, 3)]  # top group p = 0.03
    state = record(state, sizes, _tally_of(groups, per_bit, 100, round_positions(state, sizes)))
    bits = math.ceil(paper_m(900, 100, 0.03, 0.95, 0.025) / 100)
    assert bits > sizes.max()  # more than the pilot
    assert (state.tally.sampled + next_round(state)).tolist() == np.minimum(groups.population, bits).tolist()
    # the absolute margin keeps the single-shot plan
    absolute = CefRounds(groups, RoundConfig(seed=1, m_policy="highest-cef", margin="absolute"), state.sizes, state.tally)
    assert next_round(absolute) is None


def test_fi_run_accounting():
    c = fi_run_counts("cef-aware", 1000, 500, 20_000)
    assert c == {"fi_runs": 20_000, "fi_runs_phase1": 1000, "fi_runs_exhaustive": 500_000,
                 "speedup": 500_000 / 21_000, "speedup_phase2": 25.0}
    assert fi_run_counts("uniform", 1000, 500, 5000)["speedup"] == 100.0
    assert fi_run_counts("exhaustive", 1000, 500, 0)["speedup"] == 1.0
    assert measured_error(0.0105, 0.01)["rel_error"] == pytest.approx(0.05)
    assert measured_error(0.001, 0.0)["rel_error"] is None


def test_round_config_refuses_no_rounds():
    # The spec fields margin / max_rounds / max_fi_runs arrive with the pipeline wiring.
    with pytest.raises(ParameterError, match="max_rounds"):
        RoundConfig(seed=1, max_rounds=0)
