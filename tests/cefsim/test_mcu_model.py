"""The event-aware per-structure model of mcu campaigns (cefsim.mcu.EventModel): every
Phase-1 event row with C ≠ ∅ its measured P(SDC-C), else its (size, CEF group) estimate
calibrated to the size's P(SDC | k); the model's FIT is the headline FIT; exhaustive
campaigns keep their measured model; sampled models approach the exhaustive one; passes
go report block by report block."""

import tracemalloc
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest

import cefsim.mcu as mcu
import cefsim.phase1 as phase1
from cefsim.analysis.ecc import word_fit_scores
from cefsim.analysis.mitigation import structure_fit
from cefsim.local_executor import run_campaign
from cefsim.events import event_counts, event_flips, event_layout
from cefsim.spec import parse_spec

# a whole-suite run waits for cefsim.warm's A2 event kernels instead of compiling them twice
pytestmark = pytest.mark.usefixtures("a2_event_kernels")

SHARES = {"1": 0.9, "2": 0.08, "3": 0.02}
SAMPLED = {
    "robot": "al5d", "accelerator": "A2", "motion_set": {"poses": 48, "motions": 64, "grid": 16, "seed": 5},
    "environments": {"densities": ["D1"], "count": 40, "seed": 6}, "mode": "cef-aware", "M": 60, "seed": 7,
    "fault_model": {"kind": "mcu", "sizes": SHARES, "interleave": 1},
}
# the sampled-vs-exhaustive case: 256 motions (~3,200 words), 100 environments, I = 1 (so
# size-3 events pass SEC-DED and the residual model is exercised too)
EXHAUSTIVE = {**SAMPLED, "mode": "exhaustive", "motion_set": {**SAMPLED["motion_set"], "motions": 256},
              "environments": {"densities": ["D1"], "count": 100, "seed": 6}}
EXHAUSTIVE.pop("M")


def _scale(report) -> float:
    return report["bits_cdm"] / 2**20 * report["fit_raw"] * report["reuse_n"]


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    out = tmp_path_factory.mktemp("sampled")
    report, r = run_campaign(parse_spec(SAMPLED), out, n_shards=2)
    return out, report, r


@pytest.fixture(scope="module")
def exhaustive():
    report, r = run_campaign(parse_spec(EXHAUSTIVE), None, n_shards=2)
    return report, r


def _single(r):
    """The density's single-bit per-bit models (size 1 of the event model)."""
    from cefsim.campaign import single_bit_models

    return single_bit_models(r.image, r.phase1, r.plans["D1"], r.counts["D1"])


def _model(r, counts=None, spec=None, plan=None, single=True):
    """The density's event model (``single=False``: sizes ≥ 2 alone, without the single bits)."""
    m = r.mcu
    return mcu.EventModel(spec or r.spec, r.image, m.parts, plan or m.plans["D1"], counts or m.counts["D1"],
                          _single(r) if single else None)


def _single_words(r) -> np.ndarray:
    """Size 1's part of the per-word FIT / scale: share_1 / N_1 times the single-bit model."""
    n_words = int(r.image.indptr[-1])
    return sum(structure_fit(b, n_words, r.image.word_bits, 0.9 / r.image.fault_sites) for b in _single(r)())


def test_group_table_hand_case():
    """Size 1: groups a (R 10, n 2, SDC-C 4), b (R 6, nothing measured), c (R 4, n 2, 0);
    E = 2: P̂_1 = 4 / (4·2) = 0.5; raw a 1.0, b 0.5 (the size's), c 0; the unmeasured rows
    must carry (20 − 4)·0.5 = 8, the groups give them 8·1.0 + 6·0.5 = 11: c_1 = 8/11.
    Size 2: every group with unmeasured rows measured at 0 (a: R 3, n 3, SDC-C 6; b: R 5,
    n 1, 0): the unmeasured rows get P̂_2 = 6 / (4·2). Size 3: nothing measured: 0."""
    summary = mcu.McuSummary(np.array([1, 2, 3]), np.array([100, 90, 80]), np.array([20, 8, 7]), np.zeros(3, np.int64), 0)
    key = (np.array([1, 1, 1, 2, 2, 3]) << mcu.GROUP_SHIFT) | np.array([1, 2, 3, 1, 4, 2])
    t = mcu.group_table(key, [10, 6, 4, 3, 5, 7], [2, 0, 2, 3, 1, 0], [4, 0, 0, 6, 0, 0], summary,
                        {1: 0.9, 2: 0.08, 3: 0.02}, 2)
    assert t.p.tolist() == pytest.approx([8 / 11, 4 / 11, 0.0, 0.75, 0.75, 0.0], rel=1e-15)
    assert t.factor[1] == pytest.approx(8 / 11) and t.factor[2] == 0.0 and t.factor[3] == 1.0
    assert t.weight[1:4].tolist() == pytest.approx([0.9 / 100, 0.08 / 90, 0.02 / 80])
    # each size's rows sum to R_k · P̂_k: measured SDC-C / E plus the unmeasured rows' p
    own = np.array([4, 0, 0, 6, 0, 0]) / 2
    total = own + (np.array([10, 6, 4, 3, 5, 7]) - np.array([2, 0, 2, 3, 1, 0])) * t.p
    assert [total[:3].sum(), total[3:5].sum(), total[5]] == pytest.approx([20 * 0.5, 8 * 0.75, 0.0])


def test_event_group_bins():
    assert mcu.event_group(np.array([0, 1, 2, 3, 4, 7, 8, 1023, 1024])).tolist() == [0, 1, 2, 2, 3, 3, 4, 10, 11]


def _expected_word_fit(table, image, layout, label="D1"):
    """Per-word FIT / scale recomputed from the events export alone (independent of
    cefsim.mcu's tallies): groups of the rows with C ≠ ∅ by size and ⌊log2 CEF⌋ + 1,
    p̂ per group, c_k, then every row its measurement or c_k·p̂, split over its cells."""
    size = table.column("size").to_numpy().astype(np.int64)
    cef = table.column("cef").to_numpy().astype(np.int64)
    cs = table.column("cs_volume").to_numpy()
    col = table.column(f"sdc_{label}")
    measured = ~np.asarray(col.is_null())
    sdc = col.fill_null(0).to_numpy().astype(np.float64)
    ids = layout.event_ids(table.column("motion").to_numpy(), table.column("row").to_numpy(),
                           table.column("column").to_numpy(), size)
    group = np.array([0 if c == 0 else int(c).bit_length() for c in cef])
    rows = cs > 0
    n_env = 40
    ks = sorted(int(k) for k in SHARES)
    n_k = dict(zip(ks, event_counts(layout, ks).tolist()))
    p = np.zeros(size.size)
    unmeasured_groups = 0
    for k in ks[1:]:  # size 1 is the single-bit model's (not measured as events)
        of_k = rows & (size == k)
        m = of_k & measured
        p_k = sdc[m].sum() / (m.sum() * n_env)
        raw = {}
        for g in np.unique(group[of_k]):
            gm = m & (group == g)
            raw[g] = sdc[gm].sum() / (gm.sum() * n_env) if gm.any() else p_k
            unmeasured_groups += not gm.any()
        u = of_k & ~measured
        given = sum((np.count_nonzero(u & (group == g))) * v for g, v in raw.items())
        c = (u.sum() * p_k) / given
        p[u] = c * np.array([raw[g] for g in group[u]])
        p[m] = sdc[m] / n_env
        p[of_k] *= SHARES[str(k)] / n_k[k]
    word, fit, _ = word_fit_scores(layout, ids[rows], p[rows], np.zeros(int(rows.sum())), 1, np.ones(int(rows.sum())), 1.0)
    out = np.zeros(int(image.indptr[-1]))
    out[word] = fit
    return out, ids, rows, measured, unmeasured_groups


def test_unmeasured_events_get_their_groups_estimate(sampled):
    out, report, r = sampled
    layout = event_layout(r.image, 1)
    table = pq.read_table(out / "events-A2.parquet")
    expected, ids, rows, measured, unmeasured_groups = _expected_word_fit(table, r.image, layout)
    model, events_only = _model(r), _model(r, single=False)
    assert np.allclose(events_only.word_fit, expected, rtol=1e-12, atol=0)
    assert np.allclose(model.word_fit, expected + _single_words(r), rtol=1e-12, atol=0)
    assert unmeasured_groups > 0  # groups nothing was measured in take the size's estimate
    # words no measured event touches score > 0 now (they scored 0 before)
    _, touched, _ = event_flips(layout, ids[measured])
    untouched = np.setdiff1d(np.arange(model.word_fit.size), touched)
    assert np.count_nonzero(events_only.word_fit[untouched] > 0) > 0.5 * untouched.size > 0
    # the model's FIT is the headline FIT (SPEC §15), by construction per size
    m = report["densities"]["D1"]["mcu"]
    assert _scale(report) * model.word_fit.sum() == pytest.approx(m["fit"]["estimate"], rel=1e-12)
    assert _scale(report) * sum(b.p.sum() for b in model.models()) == pytest.approx(m["fit"]["estimate"], rel=1e-12)
    assert _scale(report) * model.word_ecc.sum() == pytest.approx(
        m["ecc"]["without_interleaving"]["sdc_fit"]["estimate"], rel=1e-12)
    for curve in m["mitigation"]["curves"].values():
        assert curve["fit_left"][0] == pytest.approx(m["fit"]["estimate"], rel=1e-12)
    described = m["mitigation"]["model"]["unprotected"]
    assert any(described[k]["groups"] > described[k]["groups_measured"] for k in ("2", "3"))
    assert m["mitigation"]["model"]["unprotected"]["1"]["groups_measured"] == 0


def _counts_of(r, spec) -> list:
    """The density's event counts under ``spec``'s sampling plan, taken from the
    exhaustive counts (the SDC-C of an event does not depend on which others are measured):
    the events ``mcu_phase2_shard`` would measure."""
    m = r.mcu
    plan = mcu.mcu_plan(spec, "D1", m.parts.summary, m.plans["D1"].n_environments)
    layout = mcu.layout_of(spec, r.image)
    out = []
    for c in m.counts["D1"]():
        events, ecc = m.parts.rows_in(layout, *c.motions)
        ids, ecc_ids = mcu._sample(events, plan, plan.threshold, 0), mcu._sample(ecc, plan, plan.ecc_threshold, 1)
        keep, ecc_keep = np.isin(c.event, ids), np.isin(c.ecc_event, ecc_ids)
        assert keep.sum() == ids.size and ecc_keep.sum() == ecc_ids.size
        out.append(replace(c, event=c.event[keep], sdc=c.sdc[keep], ecc_event=c.ecc_event[ecc_keep],
                           ecc_sdc=c.ecc_sdc[ecc_keep]))
    return plan, out


def _measured_only(r, spec, plan, counts, residual=False):
    """The former scores (each measured event weighted by R_k / n_k), from the library's
    ``word_fit_scores``."""
    m, layout = r.mcu, mcu.layout_of(spec, r.image)
    s = m.parts.summary
    rows = s.ecc_rows if residual else s.rows
    measured = mcu._measured(m.parts, plan, lambda: iter(counts))[1 if residual else 0]
    w = np.zeros(9)
    for i, k in enumerate(s.sizes.tolist()):
        if measured[k][0]:
            w[k] = mcu.shares(spec)[k] / float(s.events[i]) * float(rows[i]) / measured[k][0]
    ids = np.concatenate([c.ecc_event if residual else c.event for c in counts])
    sdc = np.concatenate([c.ecc_sdc if residual else c.sdc for c in counts])
    zero = np.zeros_like(sdc)
    word, fit_u, fit_e = word_fit_scores(layout, ids, zero if residual else sdc, sdc if residual else zero,
                                         plan.n_environments, w[ids % 8 + 1], 1.0)
    out = np.zeros(int(r.image.indptr[-1]))
    out[word] = fit_e if residual else fit_u
    return out


def test_exhaustive_model_is_the_measured_one(exhaustive):
    report, r = exhaustive
    spec, m = r.spec, r.mcu
    plan, counts = m.plans["D1"], list(m.counts["D1"]())
    model = _model(r)
    single = _single_words(r)
    for residual, got in ((False, model.word_fit), (True, model.word_ecc)):
        old = _measured_only(r, spec, plan, counts, residual)
        assert np.allclose(got, old + (0 if residual else single), rtol=1e-12, atol=0) and got.sum() > 0
    assert set(model.table.factor.tolist()) == {1.0}
    assert np.all((model.table.measured == model.table.rows) | (model.table.size() == 1))
    # per bit: each measured event's FIT split over its cells (cell by cell from the layout)
    layout = mcu.layout_of(spec, r.image)
    bits = np.zeros(int(r.image.indptr[-1]) * r.image.word_bits)
    for c in counts:
        v = model.table.weight[c.event % 8 + 1] * c.sdc / plan.n_environments
        for e, value in zip(c.event.tolist(), v.tolist()):
            motion = int(layout.locate([e])[0][0])
            cells = layout.flips(e)
            for address, bit in cells:
                bits[(int(r.image.indptr[motion]) + address) * r.image.word_bits + bit] += value / len(cells)
    for b in _single(r)():  # size 1: the single-bit exhaustive fractions
        bits[b.site] += 0.9 / r.image.fault_sites * b.p
    got = np.zeros_like(bits)
    for b in model.models():
        got[b.site] = b.p
    assert np.allclose(got, bits, rtol=1e-14, atol=0)
    assert report["densities"]["D1"]["mcu"]["mitigation"]["model"]["unprotected"]["3"]["calibration"] == 1.0


def _captured(truth, score, f=0.1):
    """Share of the exhaustive FIT in the top ``f`` of words by ``score`` (ties: word order)."""
    order = np.argsort(-score, kind="stable")
    return truth[order[: int(round(f * score.size))]].sum() / truth.sum()


def _group_oracle(r, model):
    """Per-word FIT / scale if every row got its group's exhaustive mean (the best any
    sample can make of the grouping; ``model`` is the exhaustive model)."""
    layout = mcu.layout_of(r.spec, r.image)
    ev, _ = r.mcu.parts.rows_in(layout, 0, r.image.n_motions)
    keep = ev.cs_volume > 0
    ids, t = ev.event[keep], model.table
    mean = t.sdc / np.maximum(t.rows, 1) / t.n_environments
    value = t.weight[ids % 8 + 1] * mean[np.searchsorted(t.key, mcu._group_keys(ids, ev.cef[keep]))]
    word, fit, _ = word_fit_scores(layout, ids, value, np.zeros(ids.size), 1, np.ones(ids.size), 1.0)
    out = np.zeros(int(r.image.indptr[-1]))
    out[word] = fit
    return out


def test_sampled_model_approaches_the_exhaustive_one(exhaustive):
    """The same campaign sampled (M events per size of 31–39 k rows, three sampling seeds):
    the group model's per-word FIT correlates with the exhaustive one where the
    measured-only scores hardly do (few words have a measured event), its top 10 % of
    words holds more of the exhaustive FIT, and at M = 100 it is near the grouping's own
    ceiling (every row its group's exhaustive mean). On the events' part (sizes ≥ 2; size 1
    is the single-bit model), measured over seeds 1–5: Pearson 0.41–0.74 (M = 20) and
    0.62–0.74 (M = 100) vs 0.05–0.25 measured-only, ceiling 0.74; top 10 % 0.24–0.39 /
    0.36–0.38 vs 0.13–0.17, ceiling 0.37, ideal 0.48. The bounds sit below the worst seed."""
    report, r = exhaustive
    whole = _model(r, single=False)  # the events' part: size 1 is the single-bit model
    truth, truth_ecc = whole.word_fit, whole.word_ecc
    ceiling = _group_oracle(r, whole)
    corr = lambda a, b: float(np.corrcoef(a, b)[0, 1])
    at = {}
    for M in (20, 100):
        for seed in (1, 2, 3):
            spec = parse_spec({**EXHAUSTIVE, "mode": "cef-aware", "M": M, "seed": seed})
            plan, counts = _counts_of(r, spec)
            model = _model(r, lambda: iter(counts), spec, plan, single=False)
            old = _measured_only(r, spec, plan, counts)
            at.setdefault(M, []).append((corr(model.word_fit, truth), _captured(truth, model.word_fit)))
            assert corr(model.word_fit, truth) > corr(old, truth) + 0.25
            assert _captured(truth, model.word_fit) > _captured(truth, old) + 0.05
            assert corr(model.word_ecc, truth_ecc) > corr(_measured_only(r, spec, plan, counts, True), truth_ecc)
            # the model's FIT is the headline estimate of this sample (SPEC §15 tallies)
            measured, ecc_measured = mcu._measured(r.mcu.parts, plan, lambda: iter(counts))
            s = r.mcu.parts.summary
            for rows, got, by in ((s.rows, model.word_fit, measured), (s.ecc_rows, model.word_ecc, ecc_measured)):
                p = mcu._p_by_size(s, rows, by, plan.n_environments, 0.95)
                want = sum(mcu.shares(spec)[k] * v["estimate"] for k, v in p.items())
                assert got.sum() == pytest.approx(want, rel=1e-12)
    c20, c100 = np.array(at[20]), np.array(at[100])
    assert c20[:, 0].min() > 0.35 and c100[:, 0].min() > 0.5 and c100[:, 0].mean() > c20[:, 0].mean()
    assert c20[:, 1].min() > 0.2 and c100[:, 1].min() > 0.25
    assert c100[:, 0].mean() > corr(ceiling, truth) - 0.1 and c100[:, 1].mean() > _captured(truth, ceiling) - 0.06
    # every row measured: the exhaustive model itself
    spec = parse_spec({**EXHAUSTIVE, "mode": "cef-aware", "M": 10**6, "seed": 1})
    plan, counts = _counts_of(r, spec)
    assert np.array_equal(_model(r, lambda: iter(counts), spec, plan, single=False).word_fit, truth)


def test_model_is_streamed_by_report_block(sampled, monkeypatch):
    """Report blocks of ~1/10 of the image: a model per block (sites inside it), the same
    numbers as one block, counts cut at other motions than the parts give the same model,
    and the pass's peak (NumPy allocations) well below the one-block pass's."""
    _, _, r = sampled
    wb, sites = r.image.word_bits, int(r.image.indptr[-1]) * r.image.word_bits
    # the parts held in memory (a campaign reads them from disk one at a time), so the
    # traced peak is the pass's own
    parts = mcu.McuParts.of([r.mcu.parts.part(i) for i in range(len(r.mcu.parts))])

    def run():
        model = mcu.EventModel(r.spec, r.image, parts, r.mcu.plans["D1"], r.mcu.counts["D1"], _single(r))
        tracemalloc.start()
        n = 0
        for b in model.models():
            n += 1
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return model, list(model.models()), n, peak

    whole, whole_bits, n_whole, peak_whole = run()
    assert n_whole == 1
    monkeypatch.setattr(phase1, "REPORT_BLOCK_SITES", sites // 10)
    blocks = phase1.report_blocks(r.image)
    model, bits, n, peak = run()
    assert n == len(blocks) >= 8
    for (lo, hi), b in zip(blocks, bits):
        assert b.site.size == 0 or (lo <= b.site[0] and b.site[-1] < hi)
    assert np.array_equal(model.word_fit, whole.word_fit) and np.array_equal(model.word_ecc, whole.word_ecc)
    assert np.array_equal(np.concatenate([b.site for b in bits]), whole_bits[0].site)
    assert np.array_equal(np.concatenate([b.p for b in bits]), whole_bits[0].p)
    assert peak < peak_whole / 5  # measured 0.21 vs 2.17 MB
    # counts in other motion ranges (each shard's counts cut in two): the same model
    counts = []
    for c in r.mcu.counts["D1"]():
        mid = (c.motions[0] + c.motions[1]) // 2
        lo = mcu.layout_of(r.spec, r.image).id_range(mid, mid)[0]
        a, e = np.searchsorted(c.event, lo), np.searchsorted(c.ecc_event, lo)
        counts += [replace(c, motions=(c.motions[0], mid), event=c.event[:a], sdc=c.sdc[:a], ecc_event=c.ecc_event[:e],
                           ecc_sdc=c.ecc_sdc[:e]),
                   replace(c, motions=(mid, c.motions[1]), event=c.event[a:], sdc=c.sdc[a:], ecc_event=c.ecc_event[e:],
                           ecc_sdc=c.ecc_sdc[e:])]
    again = _model(r, lambda: iter(counts))
    assert np.array_equal(again.word_fit, model.word_fit) and np.array_equal(again.word_ecc, model.word_ecc)
