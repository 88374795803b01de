"""Intervals and sequential rounds against the golden CDM model (SPEC §6).

The exact value is computed here, independently of Phase 2: every bit of every motion
is flipped in the stored words and the CDM model's ``collision_vector`` answers every
voxel of the grid (Algorithm 1 with all voxels as obstacles, as the paper's Phase 2
does); a bit gives SDC-C in an environment when the fault-free words detect one of its
obstacle voxels and the faulty words none. ``exact = Σ sdc / (bits × environments)``.
"""

import math

import numpy as np
import pytest

from cefsim.accelerators import encode_image
from cefsim.analysis.sequential import (
    CefGroups,
    CefRounds,
    GroupTally,
    RoundConfig,
    UniformRounds,
    cef_interval,
    fi_run_counts,
    first_round,
    margin_report,
    measured_error,
    next_round,
    record,
    round_positions,
    run_rounds,
    run_uniform_rounds,
    uniform_margin_report,
    uniform_pairs,
)
from cefsim.environments import generate_environments
from cefsim.phase1 import run_phase1
from cefsim.synthetic import synthetic_motion_set

from .golden_sdc import golden_verdicts

ENVIRONMENTS = 300
CASES = {"A1": (16, 20), "A2": (16, 12), "A4": (8, 24)}  # accelerator: (grid, motions)


class Golden:
    """Per-bit SDC-C verdicts of one accelerator from the golden CDM model."""

    def __init__(self, name: str):
        grid, motions = CASES[name]
        self.motion_set = synthetic_motion_set(motions, grid, 5)
        self.envs = generate_environments("jaco2", grid, 4.0, ENVIRONMENTS, 2)
        self.image = encode_image(name, self.motion_set)
        self.sites, self.verdicts = golden_verdicts(self.image, grid, self.envs)  # ascending: motion, address, bit
        self.sdc = self.verdicts.sum(axis=1)
        self.fault_sites = self.image.fault_sites
        self.exact = float(self.sdc.sum()) / (self.fault_sites * ENVIRONMENTS)
        # strata from Phase 1 (the grouping under test is the campaign's own)
        phase1 = run_phase1(self.image, self.motion_set)
        assert np.isin(self.sites, phase1.site).all(), "a faulting bit without a Phase-1 row"
        cef, _ = phase1.cef_groups()
        self.members = [np.asarray(phase1.site[phase1.cef == v], dtype=np.int64) for v in cef]
        self.groups = CefGroups(cef, [m.size for m in self.members], self.fault_sites, ENVIRONMENTS)
        self.member_sdc = [self.sdc_of(m) for m in self.members]

    def sdc_of(self, sites: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(self.sites, sites), max(self.sites.size - 1, 0))
        found = self.sites.size > 0 and (self.sites[pos] == sites)
        return np.where(found, self.sdc[pos] if self.sites.size else 0, 0)

    def measure(self, positions_by_group) -> GroupTally:
        group = np.concatenate([np.full(p.size, h) for h, p in enumerate(positions_by_group)])
        sdc = np.concatenate([self.member_sdc[h][p] for h, p in enumerate(positions_by_group)])
        return GroupTally.of_bits(group, sdc, ENVIRONMENTS, len(positions_by_group))

    def measure_pairs(self, ids: np.ndarray) -> tuple[int, int]:
        site, env = np.divmod(ids, ENVIRONMENTS)
        pos = np.minimum(np.searchsorted(self.sites, site), self.sites.size - 1)
        found = self.sites[pos] == site
        return int(ids.size), int(np.count_nonzero(found & self.verdicts[pos, env]))


@pytest.fixture(scope="module")
def golden():
    return {name: Golden(name) for name in CASES}


def slack(n: int, level: float) -> float:
    """Nominal coverage count minus three binomial standard deviations."""
    return n * level - 3.0 * math.sqrt(n * level * (1.0 - level))


def test_golden_cases_are_informative(golden):
    for name, g in golden.items():
        assert g.exact > 0, name
        assert g.sdc.size >= 10, name
    assert golden["A4"].exact < golden["A2"].exact  # A4: rare SDC-C


def _one_round(g: Golden, config: RoundConfig) -> CefRounds:
    state = CefRounds(g.groups, config)
    sizes = first_round(g.groups, config)
    return record(state, sizes, g.measure(round_positions(state, sizes)))


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("margin", ["absolute", "relative"])
def test_cef_aware_interval_coverage_over_200_seeds(golden, name, margin):
    g, seeds = golden[name], 200
    covered, sampled = 0, []
    for seed in range(seeds):
        state = _one_round(g, RoundConfig(seed=seed, margin=margin, M=12, max_rounds=1))
        p = cef_interval(state)
        covered += p["ci_low"] <= g.exact <= p["ci_high"]
        sampled.append(int(state.tally.sampled.sum()))
    assert max(sampled) < g.groups.population.sum() / 2  # a real sample, not an enumeration
    assert covered >= slack(seeds, 0.95), (covered, seeds)


@pytest.mark.parametrize("name", sorted(CASES))
def test_uniform_interval_coverage_over_200_seeds(golden, name):
    g, seeds = golden[name], 200
    covered = 0
    for seed in range(seeds):
        cfg = RoundConfig(seed=seed, mode="uniform", margin="absolute", max_rounds=1)
        state = UniformRounds(g.fault_sites, ENVIRONMENTS, cfg)
        ids = uniform_pairs(state, 20_000)
        n, k = g.measure_pairs(ids)
        state = UniformRounds(g.fault_sites, ENVIRONMENTS, cfg, sizes=(n,), n_eval=n, sdc=k)
        p = uniform_margin_report(state)["p_sdc"]
        covered += p["ci_low"] <= g.exact <= p["ci_high"]
    assert covered >= slack(seeds, 0.95), covered


@pytest.mark.parametrize("name", ["A4", "A2"])
def test_relative_margin_cef_aware_meets_margin_and_covers(golden, name):
    g, e = golden[name], 0.2
    met = covered = 0
    fractions = []
    for seed in range(20):
        state = run_rounds(g.groups, g.measure, RoundConfig(seed=seed, error_margin=e, max_rounds=12))
        r = margin_report(state)
        p = r["p_sdc"]
        met += r["met"] and max(p["estimate"] - p["ci_low"], p["ci_high"] - p["estimate"]) <= e * p["estimate"]
        covered += p["ci_low"] <= g.exact <= p["ci_high"]
        fractions.append(r["bits_sampled"] / g.groups.population.sum())
    assert met == 20
    assert covered >= 18, covered
    assert np.median(fractions) < 0.8  # the margin stopped the rounds, not exhaustion


@pytest.mark.parametrize("name", ["A4", "A2"])
def test_relative_margin_uniform_meets_margin_and_covers(golden, name):
    g, e = golden[name], 0.25
    met = covered = 0
    for seed in range(20):
        state = run_uniform_rounds(g.fault_sites, ENVIRONMENTS, g.measure_pairs,
                                   RoundConfig(seed=seed, error_margin=e, max_rounds=30))
        r = uniform_margin_report(state)
        p = r["p_sdc"]
        met += r["met"] and p["ci_high"] - p["estimate"] <= e * p["estimate"]
        covered += p["ci_low"] <= g.exact <= p["ci_high"]
        assert state.n_eval < g.fault_sites * ENVIRONMENTS
    assert met == 20
    assert covered >= 18, covered


@pytest.mark.parametrize("name", ["A1", "A4"])
def test_round0_reproduces_the_single_shot_plan(golden, name):
    from cefsim.analysis import plan_phase2

    g = golden[name]
    phase1 = run_phase1(g.image, g.motion_set)
    seed = np.random.SeedSequence(11)
    plan = plan_phase2("cef-aware", phase1, g.image, ENVIRONMENTS, seed=seed, label="D4", error_margin=0.1)
    cfg = RoundConfig(seed=seed, label="D4", error_margin=0.1, margin="absolute")
    state = CefRounds(g.groups, cfg)
    sizes = next_round(state)
    assert sizes.tolist() == plan.group_target.tolist()
    positions = round_positions(state, sizes)
    sites = np.sort(np.concatenate([g.members[h][p] for h, p in enumerate(positions)]))
    assert np.array_equal(sites, plan.sites)
    uplan = plan_phase2("uniform", phase1, g.image, ENVIRONMENTS, seed=seed, label="D4", error_margin=0.1)
    ustate = UniformRounds(g.fault_sites, ENVIRONMENTS, RoundConfig(seed=seed, label="D4", error_margin=0.1, mode="uniform"))
    from cefsim.analysis.sequential import next_uniform_round

    ids = uniform_pairs(ustate, next_uniform_round(ustate))
    assert np.array_equal(ids, uplan.sites * ENVIRONMENTS + uplan.pair_env)


def test_rounds_are_deterministic_and_independent_of_how_measurement_is_split(golden):
    g = golden["A2"]
    cfg = RoundConfig(seed=4, error_margin=0.2)

    def by_halves(positions):  # two "shards" measuring halves of every group, tallies added
        first = [p[: p.size // 2] for p in positions]
        second = [p[p.size // 2:] for p in positions]
        a, b = g.measure(first), g.measure(second)
        return a + b

    one = run_rounds(g.groups, g.measure, cfg)
    two = run_rounds(g.groups, by_halves, cfg)
    assert [s.tolist() for s in one.sizes] == [s.tolist() for s in two.sizes]
    assert margin_report(one) == margin_report(two)


def test_caps_stop_the_rounds_and_the_report_says_by_how_much(golden):
    g = golden["A1"]
    state = run_rounds(g.groups, g.measure, RoundConfig(seed=1, error_margin=0.01, M=10, max_rounds=2))
    r = margin_report(state)
    assert state.rounds == 2 and not r["met"] and r["ratio"] > 1.0 and not r["exhausted"]
    capped = run_rounds(g.groups, g.measure, RoundConfig(seed=1, error_margin=0.01, M=10, max_fi_runs=40 * ENVIRONMENTS))
    assert 0 < capped.fi_runs <= 40 * ENVIRONMENTS and not margin_report(capped)["met"]
    runs = fi_run_counts("cef-aware", g.fault_sites, ENVIRONMENTS, capped.fi_runs)
    assert runs["speedup"] == g.fault_sites * ENVIRONMENTS / (g.fault_sites + capped.fi_runs)
    err = measured_error(margin_report(capped)["p_sdc"]["estimate"], g.exact)
    assert err["rel_error"] is not None
