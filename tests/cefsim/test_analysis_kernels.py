"""Phase-2 SDC-C kernels against a brute-force set model of SPEC §6, and mitigation math."""

import numpy as np
import pytest

from cefsim.analysis.kernels import (
    count_sdc_all_envs,
    count_sdc_env_bitsets,
    count_sdc_octree,
    count_sdc_voxel_registers,
    cube_env_bitsets,
    pair_sdc,
)
from cefsim.analysis.mitigation import (
    BitProbabilities,
    Ordering,
    bit_position_ordering,
    fit_reduction_curve,
    mitigation_plan,
    protection_profile,
    structure_fit,
    structure_order,
)
from cefsim.analysis.phase2 import Phase2Counts, _chunks, _effect_csr, site_motion


def _csr(sets):
    indptr = np.zeros(len(sets) + 1, dtype=np.int64)
    indptr[1:] = np.cumsum([len(s) for s in sets])
    flat = np.concatenate(sets).astype(np.int32) if sets else np.zeros(0, np.int32)
    return indptr, flat


def _case(seed, n_voxels=512, motions=25, envs=150):
    rng = np.random.default_rng(seed)
    swept = [np.sort(rng.choice(n_voxels, rng.integers(4, 40), replace=False)) for _ in range(motions)]
    cand_motion, crit, added = [], [], []
    for m, s in enumerate(swept):
        for _ in range(rng.integers(0, 6)):
            crit.append(np.sort(rng.choice(s, rng.integers(0, min(5, s.size) + 1), replace=False)))
            outside = np.setdiff1d(np.arange(n_voxels), s)
            added.append(np.sort(rng.choice(outside, rng.integers(0, 3), replace=False)))
            cand_motion.append(m)
    obstacles = [np.sort(rng.choice(n_voxels, rng.integers(1, 12), replace=False)) for _ in range(envs)]
    return swept, np.array(cand_motion, dtype=np.int64), crit, added, obstacles


def _brute(swept, cand_motion, crit, added, obstacles):
    """SDC-C iff E ∩ S_m ≠ ∅ and E ∩ S'_b = ∅ with S'_b = (S_m \\ C_b) ∪ A_b."""
    out = np.zeros((cand_motion.size, len(obstacles)), dtype=bool)
    for b, m in enumerate(cand_motion):
        s = set(swept[m].tolist())
        faulty = (s - set(crit[b].tolist())) | set(added[b].tolist())
        for e, obs in enumerate(obstacles):
            o = set(obs.tolist())
            out[b, e] = bool(o & s) and not (o & faulty)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernels_match_set_model(seed):
    swept, cm, crit, added, obstacles = _case(seed)
    si, sv = _csr(swept)
    ci, cv = _csr(crit)
    ai, av = _csr(added)
    ei, ev = _csr(obstacles)
    truth = _brute(swept, cm, crit, added, obstacles)
    assert truth.sum() > 10  # the case exercises SDC-C
    got = count_sdc_all_envs(cm, 0, len(swept), si, sv, ci, cv, ai, av, ei, ev, 512, 2)
    assert np.array_equal(got, truth.sum(axis=1))
    assert np.array_equal(count_sdc_env_bitsets(cm, si, sv, ci, cv, ai, av, ei, ev, 512), truth.sum(axis=1))
    pb, pe = np.divmod(np.arange(truth.size), len(obstacles))
    verdict = pair_sdc(cm[pb], pb.astype(np.int64), pe.astype(np.int64), si, sv, ci, cv, ai, av, ei, ev)
    assert np.array_equal(verdict, truth.ravel())
    # a motion sub-range with its candidates only, one environment block
    sel = np.flatnonzero((cm >= 5) & (cm < 15))
    ci2, cv2 = _csr([crit[b] for b in sel])
    ai2, av2 = _csr([added[b] for b in sel])
    part = count_sdc_all_envs(cm[sel], 5, 15, si, sv, ci2, cv2, ai2, av2, ei, ev, 512, 1)
    assert np.array_equal(part, truth[sel].sum(axis=1))


@pytest.mark.parametrize("name", ["A3", "A3_scaled"])
def test_octree_kernel_matches_effect_kernel_on_every_site(name):
    """The octree-word kernel (no C_b / A_b lists) gives the counts of the C_b / A_b
    bitset kernel fed by the fast engine (itself checked against the golden path)."""
    from cefsim.accelerators import encode_image, get_accelerator
    from cefsim.environments import generate_environments
    from cefsim.motion_set import generate_motion_set
    from cefsim.phase1 import fault_effects

    ms = generate_motion_set("jaco2", 48, 64, 16, 1)
    envs = generate_environments("jaco2", 16, 4.0, 130, 2)  # 130: a partial last bitset word
    image = encode_image(name, ms)
    ei, ev = np.asarray(envs.obstacle_indptr, np.int64), np.asarray(envs.obstacle_voxels, np.int32)
    rng = np.random.default_rng(5)
    for sites in (np.arange(image.fault_sites, dtype=np.int64),
                  np.unique(rng.integers(0, image.fault_sites, 3000)).astype(np.int64)):
        effects = _effect_csr(fault_effects(image, ms, sites))
        motion = site_motion(image.indptr, image.word_bits, sites)
        ref = count_sdc_env_bitsets(motion, np.asarray(ms.swept_indptr, np.int64), np.asarray(ms.swept_voxels, np.int32),
                                    *effects, ei, ev, 16**3)
        assert ref.sum() > 100
        cube_bits, level_off = cube_env_bitsets(ei, ev, 4)
        for blocks in (1, 7):
            got = count_sdc_octree(sites, image.words, image.indptr, image.word_bits, 4,
                                   get_accelerator(name).address_bits, cube_bits, level_off, blocks)
            assert np.array_equal(got, ref)


def test_voxel_register_kernel_matches_effect_kernel():
    """A1 environment-major kernel == C_b / A_b bitset kernel, on all sites, a random
    subset and a motion sub-range."""
    from cefsim.accelerators import encode_image
    from cefsim.environments import generate_environments
    from cefsim.motion_set import generate_motion_set
    from cefsim.phase1 import fault_effects

    ms = generate_motion_set("jaco2", 48, 64, 16, 1)
    envs = generate_environments("jaco2", 16, 4.0, 130, 2)
    image = encode_image("A1", ms)
    ei, ev = np.asarray(envs.obstacle_indptr, np.int64), np.asarray(envs.obstacle_voxels, np.int32)
    rng = np.random.default_rng(6)
    lo, hi = int(image.indptr[10]) * image.word_bits, int(image.indptr[40]) * image.word_bits
    cases = [
        (np.arange(image.fault_sites, dtype=np.int64), 0, 64, 3),
        (np.unique(rng.integers(0, image.fault_sites, 2000)).astype(np.int64), 0, 64, 5),
        (np.arange(lo, hi, dtype=np.int64)[rng.random(hi - lo) < 0.5], 10, 40, 2),
    ]
    for sites, m0, m1, blocks in cases:
        effects = _effect_csr(fault_effects(image, ms, sites))
        motion = site_motion(image.indptr, image.word_bits, sites)
        ref = count_sdc_env_bitsets(motion, np.asarray(ms.swept_indptr, np.int64), np.asarray(ms.swept_voxels, np.int32),
                                    *effects, ei, ev, 16**3)
        assert ref.sum() > 100
        got = count_sdc_voxel_registers(sites, image.words, image.indptr, image.word_bits, m0, m1, ei, ev, 16**3, blocks)
        assert np.array_equal(got, ref)


def test_chunks_bound_sites_and_keep_motions_whole():
    motion = np.repeat(np.arange(10), [3, 0, 5, 1, 1, 0, 7, 2, 2, 2])
    chunks = _chunks(motion, 0, 10, 6)
    assert chunks[0][0] == 0 and chunks[-1][1] == 10
    assert all(a[1] == b[0] for a, b in zip(chunks, chunks[1:]))
    for m0, m1, lo, hi in chunks:
        assert np.array_equal(np.flatnonzero((motion >= m0) & (motion < m1)), np.arange(lo, hi))
        assert hi - lo <= 6 or m1 == m0 + 1


def test_counts_merge_and_bytes():
    a = Phase2Counts(np.array([1, 5]), np.array([10, 10]), np.array([0, 3]))
    b = Phase2Counts(np.array([7]), np.array([10]), np.array([2]))
    m = Phase2Counts.merge([b, a])
    assert m.site.tolist() == [1, 5, 7] and m.sdc.tolist() == [0, 3, 2]
    r = Phase2Counts.from_bytes(m.to_bytes())
    assert np.array_equal(r.site, m.site) and np.array_equal(r.n_eval, m.n_eval)
    with pytest.raises(ValueError, match="overlap"):
        Phase2Counts.merge([a, a])


def _model():
    # 6 words of 4 bits; base 0.01 everywhere except a few bits
    site = np.array([0, 1, 9, 13, 22])
    p = np.array([0.5, 0.4, 0.2, 0.0, 0.3])
    return BitProbabilities(0.01, site, p, 24)


def test_structure_fit_and_curve_by_hand():
    model = _model()
    fit = structure_fit(model, 6, 4, 2.0)
    # word 0: 0.5+0.4+0.01+0.01; word 2: 0.2+0.03; word 3: 0.0+0.03; word 5: 0.3+0.03
    assert fit == pytest.approx(2.0 * np.array([0.92, 0.04, 0.23, 0.03, 0.04, 0.33]))
    rank = structure_order(fit, seed=1, heuristic="ideal")
    assert np.argsort(rank)[:3].tolist() == [0, 5, 2]
    ordering = Ordering("ideal", rank, 4)
    profile = protection_profile(model, ordering, 2.0)
    assert profile.total_fit == pytest.approx(fit.sum())
    curve = fit_reduction_curve(profile, ordering, points=7)
    assert curve["protected_bits"] == [0, 4, 8, 12, 16, 20, 24]
    assert curve["fit_left"][1] == pytest.approx(fit.sum() - fit[0])
    assert curve["fit_left"][3] == pytest.approx(fit.sum() - fit[[0, 5, 2]].sum())
    assert curve["reduction"][0] == pytest.approx(1.0) and curve["reduction"][-1] is None


def test_bit_position_ordering_msb_first():
    # two 2-bit fields [0,2) and [2,4): MSBs are bits 1 and 3
    ordering = bit_position_ordering([("a", 0, 2), ("b", 2, 4)], 4, seed=0, n_words=3)
    pos = ordering.position(np.arange(12))
    first = np.sort(np.arange(12)[pos < 6] % 4)
    assert set(first.tolist()) == {1, 3} and np.unique(pos).size == 12


def test_mitigation_plan_latches_and_ecc():
    f = np.array([500.0, 300.0, 150.0, 40.0, 10.0])
    plan = mitigation_plan(f, accelerator="A1", word_bits=15, storage_share=(0.5, 0.3), sil_target=2)
    s = plan.summary
    assert s["fit_before"] == pytest.approx(1000.0) and s["feasible"] and s["fit_after"] <= 1000.0
    strict = mitigation_plan(f, accelerator="A1", word_bits=15, storage_share=(0.5, 0.3), sil_target=4).summary
    assert strict["feasible"] and strict["fit_after"] <= 10.0
    assert strict["area_overhead_percent"] > s["area_overhead_percent"]
    assert strict["protect_all"]["area_overhead_percent"] == pytest.approx(125.0)  # 50 % · 2.5
    assert strict["protect_all"]["power_overhead_percent"] == pytest.approx(75.0)
    # SIL 3 (100 FIT): RCC everywhere leaves 1000/6.3 = 158.7 FIT, so stronger latches are needed
    sil3 = mitigation_plan(f, accelerator="A1", word_bits=15, storage_share=(0.5, 0.3), sil_target=3)
    assert sil3.summary["fit_after"] <= 100.0 and "SEUT" in sil3.summary["structures"]
    ecc = mitigation_plan(f, accelerator="A4", word_bits=64, storage_share=(0.98, 0.98), sil_target=3).summary
    # ECC zeroes protected words: 500 and 300 and 150 must go (50 FIT left ≤ 100)
    assert ecc["structures"] == {"SEC-DED": 3} and ecc["fit_after"] == pytest.approx(50.0)
    assert ecc["area_overhead_percent"] == pytest.approx(98.0 * 3 / 5 * 8 / 64)
    assert ecc["protect_all"]["area_overhead_percent"] == pytest.approx(12.25)


def test_curve_reaches_exact_zero_without_cancellation():
    # tiny and large probabilities mixed: "total − removed" would leave round-off
    model = BitProbabilities(0.0, np.array([0, 5, 9]), np.array([0.7, 1e-9, 0.3]), 16)
    ordering = Ordering("ideal", structure_order(structure_fit(model, 4, 4, 1.0), 0, "ideal"), 4)
    curve = fit_reduction_curve(protection_profile(model, ordering, 3.0), ordering, points=5)
    assert curve["fit_left"][3] == 0.0 and curve["reduction"][3] is None
    assert curve["fit_left"][2] == pytest.approx(3e-9)
