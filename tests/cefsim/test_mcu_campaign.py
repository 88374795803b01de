"""Multi-cell upset campaigns (SPEC §15) in process: the report's MCU sections recomputed
from the exported events, single-bit equivalence, shard invariance, SEC-DED plans."""

import json
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest

from cefsim.analysis.fit import SIL_BOUNDS
from cefsim.campaign import report_json_bytes
from cefsim.local_executor import run_campaign
from cefsim.events import event_counts, event_layout
from cefsim.spec import parse_spec

# a whole-suite run waits for cefsim.warm's A2 event kernels instead of compiling them twice
pytestmark = pytest.mark.usefixtures("a2_event_kernels")

BASE = {
    "robot": "al5d",
    "accelerator": "A2",
    "motion_set": {"poses": 48, "motions": 64, "grid": 16, "seed": 5},
    "environments": {"densities": ["D1"], "count": 40, "seed": 6},
    "mode": "cef-aware",
    "error_margin": 0.1,
    "seed": 7,
}
SHARES = {"1": 0.9, "2": 0.08, "3": 0.02}
MCU = {**BASE, "fault_model": {"kind": "mcu", "sizes": SHARES, "interleave": 2}}


@pytest.fixture(scope="module")
def mcu_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcu")
    report, results = run_campaign(parse_spec(MCU), out, n_shards=1)
    return out, report, results


def _scale(report) -> float:
    return report["bits_cdm"] / 2**20 * report["fit_raw"] * report["reuse_n"]


def _fit_from_events(table, image, interleave, shares, n_env, label="D1"):
    """SPEC §15 FIT per size from the events export alone: P(SDC | k) = R_k / N_k × the
    mean SDC-C fraction of the measured rows (N_k counted from the layout)."""
    size = table.column("size").to_numpy()
    cs = table.column("cs_volume").to_numpy()
    sdc = table.column(f"sdc_{label}")
    measured = ~np.asarray(sdc.is_null())
    sdc = sdc.fill_null(0).to_numpy()
    ks = sorted(int(k) for k in shares)
    n_k = event_counts(event_layout(image, interleave), ks)
    p = {}
    for k, n in zip(ks, n_k):
        rows = int(np.count_nonzero((size == k) & (cs > 0)))
        sel = measured & (size == k)
        p[k] = rows / n * sdc[sel].sum() / (np.count_nonzero(sel) * n_env) if sel.any() else 0.0
    return p


def test_mcu_fit_by_size_recomputed_from_the_events_export(mcu_run):
    out, report, results = mcu_run
    assert {"events-A2.parquet", "bits-A2.parquet", "report.json", "report.html"} <= {p.name for p in out.iterdir()}
    table = pq.read_table(out / "events-A2.parquet")
    assert table.column_names == ["motion", "row", "column", "size", "cef", "cs_volume", "sdc_D1"]
    keys = list(zip(*(table.column(c).to_numpy() for c in ("motion", "row", "column", "size"))))
    assert keys == sorted(keys)
    d = report["densities"]["D1"]
    m = d["mcu"]
    p = _fit_from_events(table, results.image, 2, SHARES, 40)
    # size 1 is the single bits: its P(SDC | 1) and interval are the single-bit analysis's
    # (no size-1 event is measured again), the other sizes' are the events'
    single = m["single_bit"]["p_sdc"]
    assert m["p_sdc_by_size"]["1"]["source"] == "single-bit analysis" and m["p_sdc_by_size"]["1"]["measured"] == 0
    assert all(m["p_sdc_by_size"]["1"][key] == single[key] for key in ("estimate", "ci_low", "ci_high"))
    assert np.all(np.asarray(table.column("sdc_D1").is_null())[table.column("size").to_numpy() == 1])
    assert single["estimate"] > 0 and p[1] == 0.0
    p[1] = single["estimate"]
    scale = _scale(report)
    for k, share in SHARES.items():
        assert m["p_sdc_by_size"][k]["estimate"] == pytest.approx(p[int(k)], rel=1e-12)
        assert m["fit_by_size"][k]["estimate"] == pytest.approx(scale * share * p[int(k)], rel=1e-12)
        assert m["p_sdc_by_size"][k]["measured"] > 0 or k == "1"
    total = scale * sum(share * p[int(k)] for k, share in SHARES.items())
    assert m["fit"]["estimate"] == pytest.approx(total, rel=1e-12) and d["fit"] == m["fit"]  # the headline
    assert m["fit"]["ci_low"] <= m["fit"]["estimate"] <= m["fit"]["ci_high"]
    # DUE under SEC-DED at I = 2: sizes 1, 2 put one cell per word (corrected); size 3 puts
    # two cells into one word of its row (detected)
    assert m["due"]["p_due"] == {"1": 0.0, "2": 0.0, "3": 1.0}
    assert m["due"]["fit"] == pytest.approx(scale * 0.02, rel=1e-12)
    inter = m["ecc"]["with_interleaving"]
    assert inter["interleave"] == 4 and inter["due_fit"] == 0.0 and inter["sdc_fit"]["estimate"] == 0.0
    assert all(c["corrected"] > 0 and c["due"] == c["passes"] == 0 for c in inter["outcomes"].values())
    assert m["ecc"]["without_interleaving"]["due_fit"] == m["due"]["fit"]
    assert set(m["mitigation"]["plans"]) == {"secded", "secded_interleaved", "latches"}
    assert set(m["mitigation"]["curves"]) >= {"cef", "cs_volume", "uniform", "ideal", "bit_position"}
    html = (out / "report.html").read_text()
    for title in ("FIT by event size", "Single-bit vs MCU FIT, DUE FIT", "SEC-DED with and without interleaving",
                  "Mitigation plans under the fault model"):
        assert title in html
    bits = pq.read_table(out / "bits-A2.parquet")
    assert bits.column_names[-1] == "bit_cef" and float(np.asarray(bits.column("bit_cef")).max()) > 0


@pytest.mark.parametrize("heuristic", ["cef", "bit_position", "ideal"])
def test_mcu_placement_is_the_mcu_curve_at_its_budget(mcu_run, heuristic):
    from cefsim.campaign import placement

    _, report, r = mcu_run
    curve = report["densities"]["D1"]["mcu"]["mitigation"]["curves"][heuristic]
    i = 20  # f = 0.1
    m = r.mcu
    got = placement(r.spec, r.image, r.motion_set, r.phase1, r.plans["D1"], r.counts["D1"], heuristic,
                    curve["fraction"][i], r.environments["D1"], mcu=(m.parts, m.plans["D1"], m.counts["D1"]))
    assert got["protected_bits"] == curve["protected_bits"][i]
    assert got["fit_left"] == pytest.approx(curve["fit_left"][i], rel=1e-12, abs=1e-15)
    assert got["fit_total"] == pytest.approx(report["densities"]["D1"]["mcu"]["fit"]["estimate"], rel=1e-9)


def test_word_scores_agree_with_word_fit_scores(mcu_run):
    """The plans' per-word event FIT (the ideal curve's scores) is the library's
    ``word_fit_scores`` of every row with C ≠ ∅ at its model value (measured or its
    group's estimate)."""
    from cefsim.analysis.ecc import word_fit_scores
    from cefsim.analysis.mitigation import structure_fit
    from cefsim.campaign import single_bit_models
    from cefsim.mcu import EventModel, _row_values

    _, report, r = mcu_run
    m, layout = r.mcu, event_layout(r.image, 2)
    models = single_bit_models(r.image, r.phase1, r.plans["D1"], r.counts["D1"])
    model = EventModel(r.spec, r.image, m.parts, m.plans["D1"], m.counts["D1"], models)
    events, _ = m.parts.rows_in(layout, 0, r.image.n_motions)
    keep = events.cs_volume > 0
    ids, cef = events.event[keep], events.cef[keep]
    c = next(iter(m.counts["D1"]))
    assert len(m.parts) == 1 and 0 < c.event.size < ids.size  # sampled: most rows take their group's estimate
    assert np.all(c.event % 8 + 1 > 1)  # size 1 is not measured again
    value = _row_values(ids, cef, c.event, c.sdc, model.table)
    assert np.all(value[ids % 8 + 1 == 1] == 0)  # size-1 rows: the single-bit model below, not a group's
    word, fit_u, _ = word_fit_scores(layout, ids, value, np.zeros(ids.size), 1, np.ones(ids.size), 1.0)
    expected = sum(structure_fit(b, model.word_fit.size, r.image.word_bits, 0.9 / r.image.fault_sites) for b in models())
    expected[word] += fit_u
    assert np.allclose(model.word_fit, expected, rtol=1e-12, atol=0)
    assert np.isclose(model.word_fit.sum(), expected.sum(), rtol=1e-12)
    assert np.count_nonzero(model.word_fit) == np.count_nonzero(expected)


def test_bit_cef_by_motion_chunks_is_the_whole(mcu_run, monkeypatch):
    import cefsim.mcu as mcu
    from cefsim.events import bit_cef

    _, _, r = mcu_run
    p, layout = r.mcu.parts.part(0).events, event_layout(r.image, 2)
    whole = bit_cef(p, layout, {1: 0.9, 2: 0.08, 3: 0.02})
    monkeypatch.setattr(mcu, "BIT_CEF_ROWS", 700)  # several motions per piece, some pieces one motion
    site, value = mcu.chunked_bit_cef(p, layout, {1: 0.9, 2: 0.08, 3: 0.02})
    assert p.event.size > 10 * 700
    assert np.array_equal(site, whole[0]) and np.array_equal(value, whole[1])
    # the plans' cef / cs_volume word scores: word sums of bit_cef of either column
    n_words, wb = int(r.image.indptr[-1]), r.image.word_bits
    cef, cs = np.zeros(n_words), np.zeros(n_words)
    mcu._word_scores(p, layout, {1: 0.9, 2: 0.08, 3: 0.02}, cef, cs)
    for got, column in ((cef, p.cef), (cs, p.cs_volume)):
        a, b = bit_cef(replace(p, cef=column), layout, {1: 0.9, 2: 0.08, 3: 0.02})
        assert np.allclose(got, np.bincount(a // wb, weights=b, minlength=n_words), rtol=1e-12, atol=1e-12)


def test_single_bit_numbers_beside_are_the_single_campaigns(mcu_run):
    _, report, _ = mcu_run
    single, _ = run_campaign(parse_spec(BASE), None, n_shards=2)
    s = single["densities"]["D1"]
    assert report["densities"]["D1"]["mcu"]["single_bit"] == {"p_sdc": s["p_sdc"], "fit": s["fit"], "sil": s["sil"]}
    assert "mcu" not in s and "fault_model" not in single["spec"]


def test_mcu_same_bytes_at_1_and_3_shards(mcu_run, tmp_path):
    out, report, _ = mcu_run
    again, _ = run_campaign(parse_spec(MCU), tmp_path, n_shards=3)
    assert report_json_bytes(again) == report_json_bytes(report)
    for path in out.iterdir():
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


def test_size_one_interleave_one_is_the_single_bit_campaign(tmp_path):
    exhaustive = {**BASE, "mode": "exhaustive"}
    single, _ = run_campaign(parse_spec(exhaustive), None, n_shards=2)
    mcu, _ = run_campaign(parse_spec({**exhaustive, "fault_model": {"kind": "mcu", "sizes": {"1": 1.0}}}), tmp_path,
                          n_shards=2)
    m = mcu["densities"]["D1"]["mcu"]
    for key in ("estimate", "ci_low", "ci_high"):
        assert m["fit"][key] == pytest.approx(single["densities"]["D1"]["fit"][key], rel=1e-12)
    bits = pq.read_table(tmp_path / "bits-A2.parquet")
    cef = bits.column("cef").to_numpy()
    assert np.array_equal(bits.column("bit_cef").to_numpy(), cef.astype(np.float64))  # SPEC §15 bit CEF = CEF


def test_secded_plan_hand_case(tmp_path):
    """A4, I = 1, only 3-cell events: each event flips 3 bits of one word, so SEC-DED lets
    every event through unchanged (SDC FIT as unprotected, no DUE) and SEC-DED with
    interleaving 4 corrects them all; plans need interleaving, and the cheapest one
    protects the words of largest FIT first (recomputed here from the events export)."""
    spec = {**BASE, "accelerator": "A4", "mode": "exhaustive", "fit_raw": 20490.0,
            "fault_model": {"kind": "mcu", "sizes": {"3": 1.0}, "interleave": 1}}
    report, results = run_campaign(parse_spec(spec), tmp_path, n_shards=2)
    m = report["densities"]["D1"]["mcu"]
    ecc = m["ecc"]["without_interleaving"]
    assert ecc["sdc_fit"] == m["fit"] and ecc["due_fit"] == 0.0
    assert m["ecc"]["with_interleaving"]["interleave"] == 4 and m["ecc"]["with_interleaving"]["sdc_fit"]["estimate"] == 0
    table = pq.read_table(tmp_path / "events-A4.parquet")
    image = results.image
    word = image.indptr[table.column("motion").to_numpy()] + table.column("row").to_numpy()
    n3 = int(event_counts(event_layout(image, 1), [3])[0])
    fit_e = _scale(report) / n3 * table.column("sdc_D1").fill_null(0).to_numpy() / 40
    word_fit = np.bincount(word, weights=fit_e, minlength=int(image.indptr[-1]))
    total = word_fit.sum()
    assert total == pytest.approx(m["fit"]["estimate"], rel=1e-12)
    levels = [lv for lv, bound in SIL_BOUNDS.items() if total > bound]
    assert levels, "the hand case must need protection"
    top = np.cumsum(np.sort(word_fit)[::-1])
    for lv in levels:
        secded = m["mitigation"]["plans"]["secded"][lv - 1]
        assert not secded["feasible"] and secded["fit_after"] == pytest.approx(total, rel=1e-12)
        plan = m["mitigation"]["plans"]["secded_interleaved"][lv - 1]
        count = int(np.argmax(total - top <= SIL_BOUNDS[lv] * (1 - 1e-12))) + 1
        assert plan["feasible"] and plan["structures"] == count
        assert plan["area_overhead_percent"] == pytest.approx(100 * 0.98 * 8 / 64 * count / word_fit.size)
        best = m["mitigation"]["best"][lv - 1]
        assert best["family"] == "secded_interleaved" and best["feasible"]
    assert len(levels) < len(SIL_BOUNDS), "the hand case must meet a SIL unprotected too"
    for lv in set(SIL_BOUNDS) - set(levels):  # met without protection: no family named
        best = m["mitigation"]["best"][lv - 1]
        assert best == {"sil_target": lv, "family": "none", "feasible": True, "fit_after": best["fit_after"],
                        "area_overhead_percent": 0.0}
        assert best["fit_after"] == pytest.approx(total, rel=1e-12)


def test_study_compares_single_and_mcu_interleaves(tmp_path):
    from cefsim.study import expand_study
    from cefsim.local_executor import run_study

    study = {"name": "mcu", "base": {**BASE, "mode": "exhaustive", "environments": {"densities": ["D1"], "count": 20, "seed": 6}},
             "axes": {"fault_model": [{"kind": "single"}] + [{"kind": "mcu", "sizes": SHARES, "interleave": i}
                                                              for i in (1, 2, 4)]}}
    files = run_study(expand_study(study), tmp_path, n_shards=1)
    report = json.loads(files["report.json"])
    fits = [row["fit"]["estimate"] if isinstance(row["fit"], dict) else row["fit"] for row in report["table"]]
    assert len(fits) == 4 and len(set(fits)) > 1  # the MCU FIT differs from the single-bit one
