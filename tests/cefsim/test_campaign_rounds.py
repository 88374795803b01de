"""Relative-margin campaigns (SPEC §6, issue 11): Phase 2 in rounds, through the campaign
steps ``run_campaign`` uses (plan_density → phase2_shard → round_tally →
next_density_round → estimate), on an accelerator with rare SDC-C (A4) and on A2.

The exact value is computed here from the exhaustive Phase 2 counts as
Σ sdc / (fault sites × environments) — the exhaustive engine is checked against the golden
CDM path in test_analysis_phase2.py — and not by the estimator under test."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from cefsim import campaign as cc
from cefsim.analysis.phase2 import Phase2Parts, estimate, plan_sites
from cefsim.spec import parse_spec

SEEDS = range(20)


def _spec(accelerator: str, mode: str, **extra) -> dict:
    return {"robot": "jaco2", "accelerator": accelerator, "mode": mode,
            "motion_set": {"poses": 48, "motions": 48, "grid": 16, "seed": 1},
            "environments": {"densities": ["D4"], "count": 10, "seed": 2}, **extra}


@functools.lru_cache(maxsize=None)
def _inputs(accelerator: str):
    spec = parse_spec(_spec(accelerator, "exhaustive"))
    motion_set = cc.prepare_motion_set(spec)
    image = cc.prepare_image(spec, motion_set)
    phase1 = cc.phase1_shard(image, motion_set, 0, motion_set.n_motions)
    envs = cc.prepare_environments(spec, "D4")
    plan = cc.plan_density(spec, "D4", phase1, image, envs)
    counts = cc.phase2_shard(plan, image, motion_set, envs, 0, motion_set.n_motions, phase1)
    exact = int(np.asarray(counts.sdc).sum()) / (phase1.fault_sites * envs.n_environments)
    return motion_set, image, phase1, envs, exact


def _campaign(accelerator: str, mode: str, seed: int, error_margin: float) -> dict:
    """One density of a relative-margin campaign: its rounds, then its report entry."""
    motion_set, image, phase1, envs, _ = _inputs(accelerator)
    # max_rounds 20: a uniform pilot at a large margin is a few pairs, and the rounds grow
    # at most 4× each (a rare SDC-C takes ~8 rounds to be seen at all)
    spec = parse_spec(_spec(accelerator, mode, seed=seed, error_margin=error_margin, margin="relative", max_rounds=20))
    n = motion_set.n_motions
    shards = cc.motion_shards(n, 2)
    bounds = [cc.site_bounds(image, a, b) for a, b in shards]
    plan, plans, totals = cc.plan_density(spec, "D4", phase1, image, envs), [], None
    while plan is not None:
        parts = [cc.phase2_shard(plan, image, motion_set, envs, a, b, phase1) for a, b in shards]
        t = cc.round_tally(plan, phase1, Phase2Parts.of(parts, bounds), image)
        totals = t if totals is None else totals + t
        plans.append(plan)
        plan = cc.next_density_round(spec, "D4", plans, phase1, image, totals)
    config = cc.density_round_config(spec, "D4")
    zero_rows = int(cc._phase1.as_parts(phase1, image).summary.cef_rows[0])
    return estimate(plans[0], None, None, bits_cdm=1, fit_raw=1.0, reuse_n=1, totals=totals,
                    rounds=(config, len(plans), zero_rows))


@pytest.mark.parametrize(("accelerator", "mode", "error_margin"), [
    ("A4", "cef-aware", 0.1), ("A4", "uniform", 0.3), ("A2", "cef-aware", 0.05), ("A2", "uniform", 0.1),
])
def test_relative_margin_met_and_covers_exhaustive(accelerator, mode, error_margin):
    exact = _inputs(accelerator)[-1]
    assert exact > 0
    covered, rounds = 0, []
    for seed in SEEDS:
        entry = _campaign(accelerator, mode, seed, error_margin)
        p, margin = entry["p_sdc"], entry["margin"]
        # the interval meets error_margin × estimate (its larger side), as the report says
        assert margin["met"], (seed, margin)
        half = max(p["estimate"] - p["ci_low"], p["ci_high"] - p["estimate"])
        assert half <= error_margin * p["estimate"] * (1 + 1e-12), (seed, p)
        covered += p["ci_low"] <= exact <= p["ci_high"]
        rounds.append(margin["rounds"])
        assert entry["fi_runs"] < entry["fi_runs_exhaustive"] or margin["exhausted"]
    assert covered >= 18, (covered, exact)
    assert max(rounds) > 1  # the pilot alone did not meet it: rounds were run


def test_highest_cef_sizes_one_m_from_the_top_group_as_the_paper():
    """m_policy highest-cef (SPEC §6, paper §5.3): after the pilot, one round to
    min(N_h, ⌈M / E⌉) bits per group, M = Leveugle on the top group's (bits × environments)
    at its measured P(SDC) with the relative margin; then the report says whether that met
    the margin (in a campaign this small it does not, and says by how much)."""
    import math

    from cefsim.analysis.sampling import leveugle_n

    motion_set, image, phase1, envs, _ = _inputs("A1")
    spec = parse_spec(_spec("A1", "cef-aware", m_policy="highest-cef", margin="relative", error_margin=0.05))
    n = motion_set.n_motions
    plan0 = cc.plan_density(spec, "D4", phase1, image, envs)
    counts0 = cc.phase2_shard(plan0, image, motion_set, envs, 0, n, phase1)
    t0 = cc.round_tally(plan0, phase1, counts0, image)
    plan1 = cc.next_density_round(spec, "D4", [plan0], phase1, image, t0)
    assert plan1 is not None
    E = envs.n_environments
    top = int(np.flatnonzero(plan0.group_bits > 0)[-1])
    p_top = t0.sdc[top] / t0.runs[top]
    assert 0 < p_top < 1
    N = plan0.group_bits.copy()
    N[plan0.group_cef == 0] = int(cc._phase1.as_parts(phase1, image).summary.cef_rows[0])
    M = math.ceil(leveugle_n(float(N[top]) * E, 0.95, 0.05 * p_top, p_top))
    expected = np.maximum(np.minimum(N, math.ceil(M / E)) - plan0.group_target, 0)
    assert plan1.group_target.tolist() == expected.tolist()
    sites1 = plan_sites(plan1, phase1, image, 0, int(image.indptr[-1]) * image.word_bits)  # later rounds: positions, mapped by shards
    assert plan1.deferred and plan1.sites.size == 0
    assert sites1.size == int(expected.sum()) and not np.isin(sites1, plan0.sites).any()
    halves = [plan_sites(plan1, phase1, image, *cc.site_bounds(image, a, b)) for a, b in ((0, n // 2), (n // 2, n))]
    assert np.array_equal(np.concatenate(halves), sites1)  # any shard cut maps the same sites
    counts1 = cc.phase2_shard(plan1, image, motion_set, envs, 0, n, phase1)
    totals = t0 + cc.round_tally(plan1, phase1, counts1, image)
    assert cc.next_density_round(spec, "D4", [plan0, plan1], phase1, image, totals) is None  # one M, one round
    zero_rows = int(N[plan0.group_cef == 0].sum())
    entry = estimate(plan0, None, None, bits_cdm=1, fit_raw=1.0, reuse_n=1, totals=totals,
                     rounds=(cc.density_round_config(spec, "D4"), 2, zero_rows))
    assert entry["margin"]["rounds"] == 2 and entry["margin"]["met"] is False and entry["margin"]["ratio"] > 1
