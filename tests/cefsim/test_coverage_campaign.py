"""Coverage of the interval a campaign reports, against the golden CDM model (SPEC §6, issue 11).

Per seed the campaign's own steps run from spec + seed to ``p_sdc`` {``ci_low``,
``ci_high``} exactly as ``run_campaign`` runs them: ``plan_density`` (the seeded plan),
``phase2_shard`` per motion range (the Phase-2 engine flips the sampled bits and runs the
collision detection), ``shard_tally`` → ``next_density_round`` (the rounds), then the
report's estimate (``density_section``: the counts of every round re-tallied,
``estimate`` with the spec's round configuration). Only what does not depend on the
seed is built once per accelerator, as ``run_campaign(reuse=...)`` does: motion set,
image, Phase 1, environments (from an :class:`ArtifactStore`). That the loop here *is*
the campaign's is checked against ``run_campaign``'s ``report.json`` on some seeds;
the report's curves and plans (~75 % of a campaign's time here) are left out of the
other seeds.

The exact value is computed here, independently of Phase 1 and Phase 2: every bit of
every motion is flipped in the stored words and the accelerator's ``collision_vector``
answers every voxel of the grid; a bit gives SDC-C in an environment when the fault-free
words detect one of its obstacle voxels and the faulty words none.
``exact = Σ sdc / (fault sites × environments)`` on the motion set and environments the
campaign builds from the spec.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from cefsim import campaign as cc
from cefsim.analysis.phase2 import Phase2Parts, estimate, tally
from cefsim.local_executor import run_campaign
from cefsim.analysis.report import fit_scale, spec_round_config
from cefsim.phase1 import Phase1Parts
from cefsim.spec import parse_spec
from cefsim.store import ArtifactStore

from .golden_sdc import golden_verdicts

SEEDS = 200
LABEL = "D4"
ACCELERATORS = ("A1", "A2", "A4")  # A4: rare SDC-C (~3·10⁻⁴ here)
# Tiny jaco2 campaign: 24 motions at G = 8, 20 environments. error_margin 0.2 (relative,
# the default margin): at the default 2.5 % the Leveugle pilot (~1,500 bits per group)
# would enumerate every group of a campaign this small.
SPEC = {
    "robot": "jaco2",
    "motion_set": {"poses": 24, "motions": 24, "grid": 8, "seed": 1},
    "environments": {"densities": [LABEL], "count": 20, "seed": 2},
    "margin": "relative",
    "error_margin": 0.2,
}
# Spec fields of each variant. cef-aware: the single-shot plan (its pilot, 1-12 % of the
# bits, reported with the relative margin's design-effect interval); a later round costs
# ~60 ms of Neyman search each, so the cef-aware rounds are covered at 20 seeds in
# test_campaign_rounds.py. uniform: five rounds (24 → 6,144 pairs, 3-12 % of them; the
# margin is not met at 20 %), which exercises the rounds' pair draws and the re-tally of
# overlapping rounds. Not here: the absolute margin, whose bits-as-units interval at this
# pilot spans 20x the exact value (uninformative; the library's coverage of it is in
# test_sequential.py).
VARIANTS = {
    "cef-aware": {"mode": "cef-aware", "max_rounds": 1},
    "uniform": {"mode": "uniform", "max_rounds": 5},
}
# cef-aware with the default rounds (max_rounds 10): the loop below is checked against
# run_campaign on it too (bench/coverage_wired.py runs it at 200 seeds).
ROUNDS = {"cef-aware rounds": {"mode": "cef-aware"}}
def spec(name: str, variant: str, seed: int):
    """The spec of ``variant`` (a key of VARIANTS or ROUNDS, or "exhaustive") with ``seed``."""
    fields = {**VARIANTS, **ROUNDS}.get(variant, {"mode": variant})
    return parse_spec({**SPEC, "accelerator": name, "seed": seed, **fields})


def slack(n: int, level: float) -> float:
    """Nominal coverage count minus three binomial standard deviations."""
    return n * level - 3.0 * math.sqrt(n * level * (1.0 - level))


class Golden:
    """Per-bit SDC-C counts of one image from the golden CDM model (every bit, every voxel)."""

    def __init__(self, image, motion_set, envs):
        self.sites, verdicts = golden_verdicts(image, int(motion_set.grid), envs)
        self.sdc = verdicts.sum(axis=1).astype(np.int64)
        E = int(envs.n_environments)
        self.exact = float(self.sdc.sum()) / (image.fault_sites * E)


class Case:
    """One accelerator: what a campaign of the spec builds before its seed matters."""

    def __init__(self, name: str, store: ArtifactStore):
        self.name = name
        report, results = run_campaign(spec(name, "cef-aware", 0), store=store, n_shards=2)
        parts = results.phase1
        # the same two Phase-1 parts, held in memory (run_campaign's spill files would be
        # read again at every step of every seed)
        self.phase1 = Phase1Parts.of([parts.part(i) for i in range(len(parts))], results.image)
        self.results = replace(results, phase1=self.phase1)
        self.first_report = report
        self.image, self.motion_set = results.image, results.motion_set
        self.envs = cc.prepare_environments(spec(name, "cef-aware", 0), LABEL, store)  # as the campaign gets them
        self.golden = Golden(self.image, self.motion_set, self.envs)

    def rounds(self, s) -> tuple[list, Phase2Parts]:
        """Phase 2 of spec ``s`` by run_campaign's steps: the plans of its rounds and
        every round's counts."""
        image, phase1, envs = self.image, self.phase1, self.envs
        shards = phase1.ranges
        bounds = [cc.site_bounds(image, a, b) for a, b in shards]
        plan = cc.plan_density(s, LABEL, phase1, image, envs)
        plans, parts, all_bounds, totals = [], [], [], None
        while plan is not None:
            for a, b in shards:
                part = cc.phase2_shard(plan, image, self.motion_set, envs, a, b, phase1)
                parts.append(part)
                if (t := cc.shard_tally(plan, phase1, part, image, a, b)) is not None:
                    totals = t if totals is None else totals + t
            plans.append(plan)
            all_bounds += bounds
            if plan.mode == "exhaustive":
                break
            plan = cc.next_density_round(s, LABEL, plans, phase1, image, totals)
        return plans, Phase2Parts.of(parts, all_bounds)

    def density(self, s, run: tuple | None = None) -> dict:
        """The density entry the report gives for spec ``s`` (its p_sdc, margin, fi_runs,
        cef_groups), as density_section computes it: every round's counts re-tallied,
        the spec's round configuration. ``run``: :meth:`rounds` of ``s``, if at hand."""
        plans, counts = run or self.rounds(s)
        bits_cdm, reuse_n, fit_raw, _ = fit_scale(s, self.image, self.phase1)
        rounds = None
        if plans[0].mode != "exhaustive":
            rounds = (spec_round_config(s), len(plans), int(self.phase1.summary.cef_rows[0]))
        return estimate(plans[0], None, None, bits_cdm=bits_cdm, fit_raw=fit_raw, reuse_n=reuse_n,
                        totals=tally(plans[0], self.phase1, counts, self.image), rounds=rounds)


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    # Kernel results never depend on the thread count; on this loaded 2-core machine
    # waking numba's threads for kernels of a few hundred sites cost 40 ms a call.
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    store = ArtifactStore(tmp_path_factory.mktemp("store"))  # motion set and environments built once
    try:
        yield {name: Case(name, store) for name in ACCELERATORS}
    finally:
        numba.set_num_threads(threads)


def test_golden_cases_are_informative_and_the_engine_agrees(cases):
    for name, case in cases.items():
        g = case.golden
        assert g.exact > 0 and g.sites.size >= 40, name
        # the exhaustive campaign counts exactly the golden SDC-C, bit by bit: a coverage
        # failure below is the interval's, not the engine's
        s = spec(name, "exhaustive", 0)
        plan = cc.plan_density(s, LABEL, case.phase1, case.image, case.envs)
        counts = cc.merge_phase2([cc.phase2_shard(plan, case.image, case.motion_set, case.envs, a, b, case.phase1)
                                  for a, b in case.phase1.ranges])
        faulting = counts.sdc > 0
        assert np.array_equal(counts.site[faulting], g.sites), name
        assert np.array_equal(counts.sdc[faulting], g.sdc), name
        assert case.density(s)["p_sdc"]["estimate"] == pytest.approx(g.exact, rel=1e-12)
    assert cases["A4"].golden.exact < cases["A1"].golden.exact / 5  # A4: rare SDC-C


@pytest.mark.parametrize("variant", [*VARIANTS, *ROUNDS])
@pytest.mark.parametrize("name", ACCELERATORS)
def test_the_steps_here_are_run_campaigns(cases, name, variant):
    case = cases[name]
    seeds = (0, 3) if variant == "uniform" else (0,)
    for seed in seeds:
        s = spec(name, variant, seed)
        report, _ = run_campaign(s, reuse=case.results)
        wired = report["densities"][LABEL]
        mine = case.density(s)
        for key in ("margin", "fi_runs", "fi_runs_exhaustive", "interval_method"):
            assert wired[key] == mine[key], (name, variant, seed, key)
        assert wired["p_sdc"] == mine["p_sdc"], (name, variant, seed)
        assert wired["cef_groups"] == mine["cef_groups"], (name, variant, seed)
        assert (wired["margin"]["rounds"] > 1) == (variant != "cef-aware"), wired["margin"]  # rounds ran
    if variant == "cef-aware":  # the campaign that built Phase 1 reported the same
        assert case.first_report["densities"][LABEL]["p_sdc"] == case.density(spec(name, variant, 0))["p_sdc"]


CASES = [(name, variant) for name in ACCELERATORS for variant in VARIANTS]


@pytest.mark.parametrize(("name", "variant"), CASES)
def test_reported_interval_covers_the_golden_value_over_200_seeds(cases, name, variant):
    case = cases[name]
    exact = case.golden.exact
    entries = [case.density(spec(name, variant, seed)) for seed in range(SEEDS)]
    low = np.array([e["p_sdc"]["ci_low"] for e in entries])
    high = np.array([e["p_sdc"]["ci_high"] for e in entries])
    est = np.array([e["p_sdc"]["estimate"] for e in entries])
    above, below = int(np.sum(low > exact)), int(np.sum(high < exact))
    covered = SEEDS - above - below
    print(f"\n{name} {variant}: covered {covered}/{SEEDS} (exact below ci_low {above}, above ci_high {below}); "
          f"exact {exact:.4g}, median estimate {np.median(est):.4g}, median ci [{np.median(low):.3g}, "
          f"{np.median(high):.3g}], FI runs {entries[0]['fi_runs']}/{entries[0]['fi_runs_exhaustive']}")
    # informative: a sample, not an enumeration; intervals that constrain P(SDC-C)
    assert all(e["fi_runs"] <= 0.2 * e["fi_runs_exhaustive"] for e in entries)
    assert not any(e["margin"]["exhausted"] for e in entries)
    assert np.all(high < 0.5) and np.median(high) < 20 * exact
    assert np.mean(est > 0) >= 0.5
    assert covered >= slack(SEEDS, 0.95), (covered, above, below)
    # and neither end alone misses more than its one-sided share allows (the relative
    # interval's lower end once sat too close: 22 of 200 on A1, DECISIONS)
    tail = SEEDS * 0.025 + 3.0 * math.sqrt(SEEDS * 0.025 * 0.975)
    assert above <= tail and below <= tail, (above, below, tail)
