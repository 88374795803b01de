"""Phase 2 on real geometry and accelerators: golden CDM verdicts, sharding, coverage of
the intervals, FIT/SIL in the report, placement maps and the HTML page."""

import json

import numpy as np
import pytest

from cefsim.accelerators import encode_image, get_accelerator
from cefsim.analysis import (
    Phase2Counts,
    Phase2Plan,
    bit_probabilities,
    build_report,
    estimate,
    fit_per_probability,
    group_estimates,
    make_ordering,
    placement_map,
    plan_phase2,
    protection_profile,
    fit_reduction_curve,
    density_figure,
    render_html,
    run_phase2_shard,
)
from cefsim.environments import generate_environments
from cefsim.motion_set import generate_motion_set
from cefsim.phase1 import access_counts, run_phase1
from cefsim.spec import CampaignSpec

ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")
GRID = 16


@pytest.fixture(scope="module")
def motion_set():
    return generate_motion_set("jaco2", 48, 64, GRID, 1)


@pytest.fixture(scope="module")
def envs():
    return generate_environments("jaco2", GRID, 4.0, 60, 2)


@pytest.fixture(scope="module")
def built(motion_set):
    out = {}
    for name in ACCELERATORS:
        image = encode_image(name, motion_set)
        out[name] = (image, run_phase1(image, motion_set))
    return out


def golden_sdc(image, motion_set, site, obstacles_list):
    """SDC-C per environment by flipping the bit and asking the CDM model (Algorithm 1)."""
    acc = get_accelerator(image.accelerator)
    motion, address, bit = (int(x[0]) for x in image.locate(np.array([site])))
    clean = image.motion_words(motion).copy()
    faulty = clean.copy()
    faulty[address] ^= np.uint64(1) << np.uint64(bit)
    out = []
    for obstacles in obstacles_list:
        hit = acc.collision_vector(clean, image.grid, obstacles).any()
        out.append(bool(hit) and not acc.collision_vector(faulty, image.grid, obstacles).any())
    return np.array(out)


def _obstacles(envs):
    return [envs.obstacle_voxels[envs.obstacle_indptr[e]:envs.obstacle_indptr[e + 1]] for e in range(envs.n_environments)]


@pytest.mark.parametrize("name", ACCELERATORS)
def test_exhaustive_equals_golden_cdm(name, built, motion_set, envs):
    image, phase1 = built[name]
    plan = plan_phase2("exhaustive", phase1, image, envs.n_environments, seed=3, label="D4")
    counts = run_phase2_shard(plan, image, motion_set, envs, 0, motion_set.n_motions, phase1)
    assert np.array_equal(counts.site, phase1.site)
    rng = np.random.default_rng(11)
    faulting = counts.site[counts.sdc > 0]
    assert faulting.size > 0
    picks = np.unique(np.concatenate([
        rng.choice(faulting, min(12, faulting.size), replace=False),
        rng.choice(phase1.site, 12, replace=False),
        rng.integers(0, phase1.fault_sites, 12),
    ]))
    obstacles = _obstacles(envs)
    for site in picks:
        row = np.searchsorted(counts.site, site)
        measured = counts.sdc[row] if row < counts.site.size and counts.site[row] == site else 0
        assert measured == golden_sdc(image, motion_set, site, obstacles).sum(), (name, site)
    # uniform pairs give the golden verdict too
    uplan = plan_phase2("uniform", phase1, image, envs.n_environments, seed=3, label="D4", error_margin=0.05)
    ucounts = run_phase2_shard(uplan, image, motion_set, envs, phase1=phase1)
    for site in ucounts.site[:: max(1, ucounts.site.size // 25)]:
        sel = uplan.pair_env[uplan.sites == site]
        truth = golden_sdc(image, motion_set, site, [obstacles[e] for e in sel]).sum()
        assert ucounts.sdc[np.searchsorted(ucounts.site, site)] == truth


@pytest.mark.parametrize("mode", ["exhaustive", "cef-aware", "uniform"])
def test_sharding_and_bytes_do_not_change_results(mode, built, motion_set, envs):
    image, phase1 = built["A2"]
    plan = plan_phase2(mode, phase1, image, envs.n_environments, seed=5, label="D4", error_margin=0.1)
    plan = Phase2Plan.from_bytes(plan.to_bytes())
    whole = run_phase2_shard(plan, image, motion_set, envs, 0, motion_set.n_motions, phase1)
    parts = [run_phase2_shard(plan, image, motion_set, envs, a, b, phase1) for a, b in [(0, 7), (7, 40), (40, 64)]]
    merged = Phase2Counts.merge(parts)
    for field in ("site", "n_eval", "sdc"):
        assert np.array_equal(getattr(merged, field), getattr(whole, field))
    again = plan_phase2(mode, phase1, image, envs.n_environments, seed=5, label="D4", error_margin=0.1)
    assert np.array_equal(again.sites, plan.sites)
    other = plan_phase2(mode, phase1, image, envs.n_environments, seed=5, label="D3", error_margin=0.1)
    assert mode == "exhaustive" or not np.array_equal(other.sites, plan.sites)


def _exact(phase1, image, motion_set, envs):
    plan = plan_phase2("exhaustive", phase1, image, envs.n_environments, seed=0)
    counts = run_phase2_shard(plan, image, motion_set, envs, phase1=phase1)
    return estimate(plan, phase1, counts, bits_cdm=image.fault_sites, fit_raw=20.49, reuse_n=1)


@pytest.mark.parametrize("mode, margin", [("cef-aware", 0.1), ("uniform", 0.03)])
def test_intervals_cover_exhaustive_value(mode, margin, built, motion_set, envs):
    image, phase1 = built["A1"]
    exact = _exact(phase1, image, motion_set, envs)["p_sdc"]["estimate"]
    assert exact > 0
    hits, widths = 0, []
    for seed in range(20):
        plan = plan_phase2(mode, phase1, image, envs.n_environments, seed=seed, label="D4", error_margin=margin)
        assert mode == "uniform" or (plan.group_target < plan.group_bits).any()  # really sampled
        counts = run_phase2_shard(plan, image, motion_set, envs, phase1=phase1)
        p = estimate(plan, phase1, counts, bits_cdm=image.fault_sites, fit_raw=20.49, reuse_n=1)["p_sdc"]
        hits += p["ci_low"] <= exact <= p["ci_high"]
        widths.append(p["ci_high"] - p["ci_low"])
    assert hits >= 18, hits
    assert np.median(widths) < 4 * margin


def test_cef_aware_counts_runs_and_groups(built, motion_set, envs):
    image, phase1 = built["A2"]
    plan = plan_phase2("cef-aware", phase1, image, envs.n_environments, seed=1, label="D4", error_margin=0.1)
    counts = run_phase2_shard(plan, image, motion_set, envs, phase1=phase1)
    exact = _exact(phase1, image, motion_set, envs)
    d = estimate(plan, phase1, counts, bits_cdm=image.fault_sites, fit_raw=20.49, reuse_n=1,
                 exact=exact["p_sdc"]["estimate"])
    assert d["fi_runs"] == phase1.fault_sites + plan.sites.size * envs.n_environments
    assert d["speedup"] == pytest.approx(phase1.fault_sites * envs.n_environments / d["fi_runs"])
    assert sum(g["bits"] for g in d["cef_groups"]) == phase1.fault_sites
    assert [g["sampled"] for g in d["cef_groups"]] == plan.group_target.tolist()
    assert d["exhaustive"]["abs_error"] == pytest.approx(abs(d["p_sdc"]["estimate"] - exact["p_sdc"]["estimate"]))
    ex = exact["cef_groups"]
    assert all(g["ci_low"] == g["p_sdc"] == g["ci_high"] for g in ex)
    # CEF-0 group: only its bits with C_b ≠ ∅ (zero-CEF Phase-1 rows) can fault
    share = np.count_nonzero(phase1.cef == 0) / d["cef_groups"][0]["bits"]
    assert d["cef_groups"][0]["cef"] == 0 and d["cef_groups"][0]["ci_high"] <= share + 1e-12
    # Eq. 1: the overall estimate is the bit-weighted mean of the groups
    assert d["p_sdc"]["estimate"] == pytest.approx(
        sum(g["bits"] * g["p_sdc"] for g in d["cef_groups"]) / phase1.fault_sites)


@pytest.fixture(scope="module")
def report(built, motion_set, envs):
    image, phase1 = built["A2"]
    spec = CampaignSpec.model_validate({
        "robot": "jaco2", "accelerator": "A2",
        "motion_set": {"poses": 48, "motions": 64, "grid": GRID, "seed": 1},
        "environments": {"densities": [4.0], "count": 60, "seed": 2}, "mode": "exhaustive",
    })
    plan = plan_phase2("exhaustive", phase1, image, envs.n_environments, seed=3)
    counts = run_phase2_shard(plan, image, motion_set, envs, phase1=phase1)
    access = access_counts(image, motion_set)
    args = (spec, motion_set, {"4": envs}, image, phase1, {"4": plan}, {"4": counts}, access)
    return build_report(*args), args


def test_report_keys_fit_and_determinism(report):
    rep, args = report
    text = json.dumps(rep, sort_keys=True, allow_nan=False)
    assert text == json.dumps(build_report(*args), sort_keys=True, allow_nan=False)
    d = rep["densities"]["4"]
    for key in ("p_sdc", "fit", "sil", "fi_runs", "cef_groups", "density_percent", "speedup", "mitigation"):
        assert key in d
    image = args[3]
    acc = get_accelerator("A2")
    expected = acc.bits_cdm(image) / 2**20 * d["p_sdc"]["estimate"] * 20.49 * acc.reuse_n
    assert d["fit"]["estimate"] == pytest.approx(expected)
    assert rep["bits_cdm"] == acc.bits_cdm(image) and rep["fault_sites"] == image.fault_sites
    curves = d["mitigation"]["curves"]
    assert set(curves) == {"cef", "cs_volume", "bit_position", "access_frequency", "box_volume", "uniform", "ideal"}
    # exhaustive ideal is the best possible selection at every budget
    for name, c in curves.items():
        assert all(i <= x + 1e-9 for i, x in zip(curves["ideal"]["fit_left"], c["fit_left"])), name
    assert curves["cef"]["fit_left"][20] < curves["uniform"]["fit_left"][20]


@pytest.mark.parametrize("heuristic", ["cef", "bit_position", "ideal"])
def test_placement_map_fit_equals_curve(report, heuristic):
    rep, (spec, motion_set, _, image, phase1, plans, counts, access) = report
    plan, cnt = plans["4"], counts["4"]
    model = bit_probabilities(plan, phase1, cnt, group_estimates(plan, phase1, cnt))
    acc = get_accelerator("A2")
    scale = fit_per_probability(acc.bits_cdm(image), image.fault_sites, 20.49, acc.reuse_n)
    ordering = make_ordering(heuristic, phase1=phase1, image=image, seed=spec.seed, fields=acc.fields(GRID),
                             access=access, ideal=model)
    curve = rep["densities"]["4"]["mitigation"]["curves"][heuristic]
    for i in (10, 50, 120):
        pm = placement_map(model, ordering, image, scale, curve["fraction"][i])
        assert pm["protected_bits"] == curve["protected_bits"][i]
        assert pm["fit_left"] == pytest.approx(curve["fit_left"][i], rel=1e-9, abs=1e-12)
        assert pm["fit_total"] - sum(r["fit"] for r in pm["rows"]) == pytest.approx(pm["fit_left"], rel=1e-9, abs=1e-9)
        assert sum(r["bits"] for r in pm["rows"]) == pm["protected_bits"]
    bits_map = placement_map(model, ordering, image, scale, 1000)
    assert bits_map["protected_bits"] <= 1000


def test_html_is_self_contained(report):
    page = render_html(report[0])
    assert page.count("<svg") == 3 and "SIL" in page and "area overhead" in page
    assert not any(ref in page for ref in ("src=", "<link", "<script", "url(http", "href=\"http"))
    assert page == render_html(report[0])


def test_density_figures_drawn_apart_are_the_same_page(report):
    """The service draws each density's figure in its own task, from the section read back
    from JSON; the page must be the one drawn in one go."""
    rep = report[0]
    section = json.loads(json.dumps(rep["densities"]["4"]))
    assert render_html(rep, {"4": density_figure("4", section)}) == render_html(rep)
    assert render_html(rep, {"4": "<svg>elsewhere</svg>"}).count("elsewhere") == 1


def test_shard_tallies_travel_with_their_counts_and_add_up_to_the_round(built, motion_set, envs):
    """A shard's tally is stored in its counts' npz (``Phase2Counts.to_bytes(**tally.members())``): the
    counts read back unchanged, the tally read back equal, and the shards' tallies of a
    round add up to the round's tally computed from every count at once."""
    from cefsim import campaign as cc
    from cefsim.analysis.phase2 import Phase2Counts, Phase2Tally, tally

    image, phase1 = built["A2"]
    plan = plan_phase2("cef-aware", phase1, image, envs.n_environments, seed=1, label="D4", error_margin=0.1)
    n = motion_set.n_motions
    cuts = [(0, n // 3), (n // 3, n)]
    parts = [run_phase2_shard(plan, image, motion_set, envs, a, b, phase1) for a, b in cuts]
    tallies = [cc.shard_tally(plan, phase1, c, image, a, b) for c, (a, b) in zip(parts, cuts)]
    for c, t in zip(parts, tallies):
        data = c.to_bytes(**t.members())
        back = Phase2Counts.from_bytes(data)
        assert all(np.array_equal(getattr(back, k), getattr(c, k)) for k in ("site", "n_eval", "sdc"))
        got = Phase2Tally.from_members(data)
        assert all(np.array_equal(np.asarray(getattr(got, k)), np.asarray(getattr(t, k))) for k in vars(t))
    assert Phase2Tally.from_members(parts[0].to_bytes()) is None  # a row stored without its tally
    whole = tally(plan, phase1, Phase2Counts.merge(parts), image)
    summed = tallies[0] + tallies[1]
    assert all(np.array_equal(np.asarray(getattr(summed, k)), np.asarray(getattr(whole, k))) for k in vars(whole))
    assert int(summed.sdc.sum()) == int(sum(c.sdc.sum() for c in parts)) > 0
    ex = plan_phase2("exhaustive", phase1, image, envs.n_environments, seed=1)
    assert cc.shard_tally(ex, phase1, run_phase2_shard(ex, image, motion_set, envs, 0, n, phase1), image, 0, n) is None
