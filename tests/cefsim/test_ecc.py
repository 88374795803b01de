"""SEC-DED per word under multi-cell upsets (SPEC §15): hand cases and the engine."""

from types import SimpleNamespace

import numpy as np
import pytest

from cefsim.accelerators import encode_image
from cefsim.analysis.ecc import (
    CORRECTED,
    DUE,
    PASSES,
    due_fit,
    ecc_event_counts,
    ecc_event_sdc,
    ecc_outcome,
    ecc_residual,
    run_ecc_phase1,
    word_fit_scores,
)
from cefsim.analysis.event_sdc import event_sdc_counts, p_sdc_by_size
from cefsim.events import all_events, event_flips, event_layout, golden_flip_effect
from cefsim.synthetic import synthetic_motion_set

# a whole-suite run waits for cefsim.warm's A2 event kernels instead of compiling them twice
pytestmark = pytest.mark.usefixtures("a2_event_kernels")


def test_one_two_three_flips_in_a_word():
    # three events: 1 flip in word 10; 2 flips in word 11; 3 flips in word 12
    ptr = np.array([0, 1, 2, 3])
    word = np.array([10, 11, 12])
    mask = np.array([0b1, 0b110, 0b111000], dtype=np.uint64)
    assert ecc_outcome(ptr, mask).tolist() == [CORRECTED, DUE, PASSES]
    outcome, res_ptr, res_word, res_mask = ecc_residual(ptr, word, mask)
    assert res_ptr.tolist() == [0, 0, 0, 1] and res_word.tolist() == [12] and res_mask.tolist() == [0b111000]


def test_mixed_words_in_one_event():
    # 1 + 3 flips: the single one is corrected, the triple passes alone
    outcome, res_ptr, res_word, res_mask = ecc_residual(np.array([0, 2]), np.array([4, 5]), np.array([1, 7], dtype=np.uint64))
    assert outcome.tolist() == [PASSES] and res_word.tolist() == [5] and res_mask.tolist() == [7]
    # a double beside a triple: detected, nothing passes
    outcome, res_ptr, _, _ = ecc_residual(np.array([0, 2]), np.array([4, 5]), np.array([3, 7], dtype=np.uint64))
    assert outcome.tolist() == [DUE] and res_ptr.tolist() == [0, 0]


def _one_motion(voxels, grid=8):
    voxels = np.asarray(sorted(voxels), dtype=np.int32)
    return SimpleNamespace(grid=grid, reach_m=0.9, n_motions=1, swept_indptr=np.array([0, voxels.size]), swept_voxels=voxels)


def test_interleave_splits_a_three_cell_event_into_corrected_words():
    image = encode_image("A4", _one_motion([1, 2, 3]))
    for interleave, expected in ((1, PASSES), (2, DUE), (4, CORRECTED)):
        layout = event_layout(image, interleave)
        eid = layout.event_ids(0, 0, 8, 3)
        ptr, word, mask = event_flips(layout, eid[None])
        assert np.bitwise_count(mask).tolist() == {1: [3], 2: [2, 1], 4: [1, 1, 1]}[interleave]
        assert ecc_outcome(ptr, mask).tolist() == [expected]


def test_event_counts_by_outcome_match_enumeration():
    ms = synthetic_motion_set(3, 8, seed=3)
    image = encode_image("A1", ms)  # 9-bit words, word counts not multiples of I: short rows
    for interleave in (1, 2, 4):
        layout = event_layout(image, interleave)
        counts = ecc_event_counts(layout, (1, 2, 3, 5))
        ids = all_events(layout, (1, 2, 3, 5))
        outcome = ecc_outcome(*(event_flips(layout, ids)[i] for i in (0, 2)))
        for k in (1, 2, 3, 5):
            sel = ids % 8 + 1 == k
            assert counts[k] == {
                "corrected": int((outcome[sel] == CORRECTED).sum()),
                "due": int((outcome[sel] == DUE).sum()),
                "passes": int((outcome[sel] == PASSES).sum()),
            }
        assert counts[1]["corrected"] == (ids % 8 == 0).sum()
    fit = due_fit(1000, ecc_event_counts(event_layout(image, 1), (1, 2, 3)), {1: 0.9, 2: 0.08, 3: 0.02}, 20.49, 3600)
    assert fit["p_due"] == {1: 0.0, 2: 1.0, 3: 0.0}
    assert fit["fit"] == pytest.approx(1000 / 2**20 * 20.49 * 3600 * 0.08)


def _environments(grid, n, density, seed):
    rng = np.random.default_rng(seed)
    envs = [np.flatnonzero(rng.random(grid**3) < density).astype(np.int32) for _ in range(n)]
    return SimpleNamespace(
        n_environments=n,
        obstacle_indptr=np.concatenate([[0], np.cumsum([e.size for e in envs])]).astype(np.int64),
        obstacle_voxels=np.concatenate(envs),
    )


@pytest.mark.parametrize("name", ["A2", "A4"])
def test_ecc_phase1_and_sdc_on_residuals_equal_golden(name):
    """Sizes up to 6 at I = 2 give words with 3 flips; what passes is checked against the
    golden path on the residual flips alone."""
    ms = synthetic_motion_set(2, 8, seed=8)
    image = encode_image(name, ms)
    layout = event_layout(image, 2)
    sizes = (1, 2, 3, 5, 6)
    ecc = run_ecc_phase1(image, ms, layout, sizes)
    ids = all_events(layout, sizes)
    outcome, res_ptr, res_word, res_mask = ecc_residual(*event_flips(layout, ids))
    rows = []
    for i in np.flatnonzero(outcome == PASSES):
        m = int(layout.locate([ids[i]])[0][0])
        flips = [
            (int(w - image.indptr[m]), b)
            for w, mk in zip(res_word[res_ptr[i] : res_ptr[i + 1]], res_mask[res_ptr[i] : res_ptr[i + 1]])
            for b in range(64)
            if int(mk) >> b & 1
        ]
        g = golden_flip_effect(image, ms, m, flips)
        if g.cef or g.cs_volume:
            rows.append((int(ids[i]), g.cef, g.cs_volume))
    assert rows and [tuple(r) for r in zip(ecc.event.tolist(), ecc.cef.tolist(), ecc.cs_volume.tolist())] == rows
    envs = _environments(8, 30, 0.02, 4)
    outcome2, sdc_ecc = ecc_event_sdc(image, ms, layout, ids, envs)
    assert np.array_equal(outcome2, outcome)
    assert np.all(sdc_ecc[outcome != PASSES] == 0)
    plain = event_sdc_counts(image, ms, layout, ids, envs).sdc
    # with I = 1 every word of a size-k ≥ 3 event passes whole: same SDC-C as unprotected
    layout1 = event_layout(image, 1)
    big = all_events(layout1, (3,))
    assert np.array_equal(ecc_event_sdc(image, ms, layout1, big, envs)[1], event_sdc_counts(image, ms, layout1, big, envs).sdc)
    # per-word scores sum to the FIT of the events, unprotected and under SEC-DED
    weight = np.full(ids.size, 1e-3)
    word, unprotected, secded = word_fit_scores(layout, ids, plain, sdc_ecc, envs.n_environments, weight, 100.0)
    assert np.all(np.diff(word) > 0)
    assert unprotected.sum() == pytest.approx((weight * plain).sum() * 100.0 / envs.n_environments)
    assert secded.sum() == pytest.approx((weight * sdc_ecc).sum() * 100.0 / envs.n_environments)
    # P(SDC | k) under ECC from the residual Phase 1 and residual counts
    from cefsim.analysis.event_sdc import EventSdcCounts

    measured = EventSdcCounts(ids[outcome == PASSES], sdc_ecc[outcome == PASSES], envs.n_environments)
    p = p_sdc_by_size(ecc, EventSdcCounts(ecc.event, measured.sdc[np.searchsorted(measured.event, ecc.event)], 30))
    assert p[1]["estimate"] == p[2]["estimate"] == 0.0
    size = ids % 8 + 1
    for i, k in enumerate(sizes):
        assert p[k]["estimate"] == pytest.approx(sdc_ecc[size == k].sum() / (30 * ecc.events[i]))


@pytest.mark.parametrize("interleave", [1, 2])
def test_a2_ecc_phase1_in_the_kernel_equals_the_residual_flip_sets(interleave):
    """A2's SEC-DED Phase 1 applies SEC-DED inside its event kernel: the same rows as the
    residual flip sets of every event through the event-list engine (``flip_cef``)."""
    from cefsim.events.engine import flip_cef
    from cefsim.motion_set import generate_motion_set

    ms = generate_motion_set("jaco2", 32, 48, 32, 5)
    image = encode_image("A2", ms)
    layout = event_layout(image, interleave)
    sizes = (1, 2, 3, 5, 7)  # at I = 2 sizes 5 and 7 put 3 and 4 flips in a word
    ecc = run_ecc_phase1(image, ms, layout, sizes, 0, 16)
    ids = all_events(layout, sizes, 0, 16)
    outcome, res_ptr, res_word, res_mask = ecc_residual(*event_flips(layout, ids))
    passing = np.flatnonzero(outcome == PASSES)
    starts, stops = res_ptr[passing], res_ptr[passing + 1]
    ptr = np.concatenate([[0], np.cumsum(stops - starts)]).astype(np.int64)
    take = np.repeat(starts - ptr[:-1], stops - starts) + np.arange(ptr[-1])
    cef, cs = flip_cef(image, ms, ptr, res_word[take], res_mask[take])
    keep = (cef > 0) | (cs > 0)
    assert keep.sum() > 50
    assert np.array_equal(ecc.event, ids[passing][keep])
    assert np.array_equal(ecc.cef, cef[keep]) and np.array_equal(ecc.cs_volume, cs[keep])


@pytest.mark.parametrize("interleave, sizes", [(1, (1, 2)), (2, (1, 2, 3, 4)), (4, (1, 3, 5, 8))])
def test_ecc_phase1_without_a_passing_size_has_no_rows(interleave, sizes):
    """Sizes up to 2·I put at most two cells in a word: no event passes SEC-DED, so the
    residual Phase 1 has no rows (taken without enumerating) — as the enumeration says."""
    ms = synthetic_motion_set(2, 8, seed=8)
    for name in ("A2", "A4"):
        image = encode_image(name, ms)
        layout = event_layout(image, interleave)
        ecc = run_ecc_phase1(image, ms, layout, sizes)
        outcome = ecc_outcome(*event_flips(layout, all_events(layout, sizes))[::2])
        assert not np.any(outcome == PASSES) and ecc.event.size == 0
        assert ecc.events.sum() == outcome.size
