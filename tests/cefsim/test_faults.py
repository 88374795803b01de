"""Multi-cell upsets (SPEC §15): layout, fast engine == golden path, Phase 2 per size, FIT."""

import io
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from cefsim.accelerators import encode_image
from cefsim.errors import ParameterError
from cefsim.analysis.event_sdc import EventSdcCounts, event_sdc_counts, mcu_fit, p_sdc_by_size, sample_event_rows
from cefsim.events import (
    EventPhase1Result,
    EventsParquetWriter,
    all_events,
    bit_cef,
    candidate_events,
    event_counts,
    event_effects,
    event_flips,
    event_layout,
    golden_event_effect,
    run_event_phase1,
    valid_events,
    write_events_parquet,
)
from cefsim.analysis.fit import fit_rate
from cefsim.phase1 import run_phase1
from cefsim.spec import parse_spec
from cefsim.synthetic import synthetic_motion_set

# a whole-suite run waits for cefsim.warm's A2 event kernels instead of compiling them twice
pytestmark = pytest.mark.usefixtures("a2_event_kernels")

SIZES = (1, 2, 3)


def one_motion(voxels, grid=8):
    voxels = np.asarray(sorted(voxels), dtype=np.int32)
    return SimpleNamespace(grid=grid, reach_m=0.9, n_motions=1, swept_indptr=np.array([0, voxels.size]), swept_voxels=voxels)


def v(x, y, z, grid=8):
    return x + grid * y + grid * grid * z


def assert_fast_equals_golden(image, ms, layout, ids, phase1):
    """event_effects and run_event_phase1 agree with golden_event_effect on every event."""
    effects = event_effects(image, ms, layout, ids)
    assert np.array_equal(effects.site, np.unique(ids))
    row = np.searchsorted(phase1.event, effects.site)
    has_row = (row < phase1.event.size) & (phase1.event[np.minimum(row, max(phase1.event.size - 1, 0))] == effects.site)
    for i in range(len(effects)):
        g = golden_event_effect(image, ms, layout, int(effects.site[i]))
        where = tuple(int(x[0]) for x in layout.locate([effects.site[i]]))
        assert np.array_equal(effects.critical(i), g.critical), where
        assert np.array_equal(effects.added(i), g.added), where
        assert (effects.cef[i], effects.cs_volume[i]) == (g.cef, g.cs_volume), where
        expected = (phase1.cef[row[i]], phase1.cs_volume[row[i]]) if has_row[i] else (0, 0)
        assert expected == (g.cef, g.cs_volume), where
        assert has_row[i] == (g.cef > 0 or g.cs_volume > 0), where


# --- layout -----------------------------------------------------------------------------


def test_layout_ids_flips_and_counts_with_a_short_last_row():
    # A1 at G = 8: 9-bit words; 3 words at I = 2 → rows of 2 and 1 word(s).
    ms = one_motion([v(0, 0, 0), v(1, 0, 0), v(2, 0, 0)])
    image = encode_image("A1", ms)
    layout = event_layout(image, 2)
    assert layout.columns == 18 and layout.row_indptr.tolist() == [0, 2]
    # column j·I + i is bit j of address r·I + i
    eid = int(layout.event_ids(0, 0, 3, 3))
    assert layout.flips(eid) == [(1, 1), (0, 2), (1, 2)]
    ptr, word, mask = event_flips(layout, [eid])
    assert ptr.tolist() == [0, 2] and word.tolist() == [0, 1] and mask.tolist() == [0b100, 0b110]
    # the short row (address 2 alone) has only columns 0, 2, 4, ..., so only size 1
    ids = all_events(layout, SIZES)
    motion, row, column, size = layout.locate(ids)
    short = row == 1
    assert set(size[short].tolist()) == {1} and np.all(column[short] % 2 == 0)
    assert short.sum() == 9
    # full row: 18 − k + 1 starts per size
    assert [(size[~short] == k).sum() for k in SIZES] == [18, 17, 16]
    assert event_counts(layout, SIZES).tolist() == [27, 17, 16]
    assert np.all(np.diff(ids) > 0) and np.all(valid_events(layout, ids))
    assert not valid_events(layout, layout.event_ids([0, 0], [1, 0], [0, 17], [2, 2])).any()


def test_layout_refuses_bad_interleave_and_sizes():
    image = encode_image("A4", one_motion([0]))
    for bad in (3, 0, 32):
        with pytest.raises(ParameterError) as e:
            event_layout(image, bad)
        assert e.value.field == "fault_model.interleave"
    with pytest.raises(ParameterError) as e:
        all_events(event_layout(image, 1), [0, 9])
    assert e.value.field == "fault_model.sizes"


# --- hand-worked examples ----------------------------------------------------------------


def test_a1_two_cell_event_in_one_coordinate_field():
    """Register (1,0,0) (x = 001): bits 0–1 of x flip → x = 010, the voxel moves to
    (2,0,0). C = {(1,0,0)}; A = {(2,0,0)} covers its +x face, (0,0,0) its −x face; −y
    and −z are grid boundary, +y and +z open: CEF 4."""
    ms = one_motion([v(0, 0, 0), v(1, 0, 0)])
    image = encode_image("A1", ms)
    layout = event_layout(image, 1)
    eid = int(layout.event_ids(0, 1, 0, 2))
    assert layout.flips(eid) == [(1, 0), (1, 1)]
    for effect in (golden_event_effect(image, ms, layout, eid), event_effects(image, ms, layout, [eid])):
        critical = effect.critical if hasattr(effect, "cs_volume") and not hasattr(effect, "site") else effect.critical(0)
        added = effect.added if not hasattr(effect, "site") else effect.added(0)
        cef = effect.cef if not hasattr(effect, "site") else effect.cef[0]
        assert critical.tolist() == [v(1, 0, 0)] and added.tolist() == [v(2, 0, 0)] and cef == 4
    # Bits 1–2 of x of (0,0,0) → x = 110: (6,0,0) is no neighbour; only +x is covered: CEF 5.
    g = golden_event_effect(image, ms, layout, int(layout.event_ids(0, 0, 1, 2)))
    assert (g.critical.tolist(), g.added.tolist(), g.cef) == ([v(0, 0, 0)], [v(6, 0, 0)], 5)


def test_a4_two_cell_event_with_interleave_2_touches_two_words():
    """I = 2: row 0 holds words 0 and 1; columns 11 and 12 are bit 5 of word 1 (voxel
    69 = (5,0,1)) and bit 6 of word 0 (voxel 6 = (6,0,0)). S_m = {6, 7, 69}: both flips
    clear swept voxels: C = {6, 69}; faces: voxel 6 covered only at +x by 7 → 5;
    voxel 69 exposed on all six → CEF 11."""
    ms = one_motion([6, 7, 69])
    image = encode_image("A4", ms)
    layout = event_layout(image, 2)
    eid = int(layout.event_ids(0, 0, 11, 2))
    assert layout.flips(eid) == [(1, 5), (0, 6)]
    g = golden_event_effect(image, ms, layout, eid)
    f = event_effects(image, ms, layout, [eid])
    assert (g.critical.tolist(), g.added.tolist(), g.cef, g.cs_volume) == ([6, 69], [], 11, 2)
    assert (f.critical(0).tolist(), f.added(0).tolist(), int(f.cef[0]), int(f.cs_volume[0])) == ([6, 69], [], 11, 2)
    # The same columns at I = 1 are bits 11–12 of word 0: voxels 11, 12 join as A.
    layout1 = event_layout(image, 1)
    g1 = golden_event_effect(image, ms, layout1, int(layout1.event_ids(0, 0, 11, 2)))
    assert (g1.critical.tolist(), g1.added.tolist(), g1.cef) == ([], [11, 12], 0)


def test_a3_status_and_next_addr_bits_in_one_event():
    """Root: octant 0 partial (child at next_addr = 1), octant 7 full. Bits 15–16 flip
    octant 7's full flag and next_addr bit 0: octant 7 (64 voxels) is lost, octant 0's
    child pointer now points at the root itself, which still finds (0,0,0) (its octant 0
    is partial all the way down). CEF: 3·16 boundary faces + 3·16 faces toward the rest."""
    octant7 = [v(x, y, z) for z in range(4, 8) for y in range(4, 8) for x in range(4, 8)]
    ms = one_motion([v(0, 0, 0)] + octant7)
    image = encode_image("A3", ms)
    root = int(image.words[0])
    assert root & 0xFFFF == (1 << 0) | (2 << 14) and root >> 16 == 1
    layout = event_layout(image, 1)
    eid = int(layout.event_ids(0, 0, 15, 2))
    assert layout.flips(eid) == [(0, 15), (0, 16)]
    g = golden_event_effect(image, ms, layout, eid)
    f = event_effects(image, ms, layout, [eid])
    assert g.critical.tolist() == sorted(octant7) and g.added.size == 0 and (g.cef, g.cs_volume) == (96, 64)
    assert np.array_equal(f.critical(0), g.critical) and f.added(0).size == 0 and (f.cef[0], f.cs_volume[0]) == (96, 64)


# --- fast engine == golden path ----------------------------------------------------------


def _checked_events(image, ms, layout, sizes, rng, n_other):
    """Every candidate event plus ``n_other`` random non-candidates (which must have no
    effect); for A1/A2 the candidates are all events."""
    everything = all_events(layout, sizes)
    candidates = candidate_events(image, ms, layout, sizes, 0, image.n_motions)
    others = np.setdiff1d(everything, candidates)
    if others.size > n_other:
        others = rng.choice(others, n_other, replace=False)
    return np.concatenate([candidates, others])


@pytest.mark.parametrize("interleave", [1, 2, 4])
@pytest.mark.parametrize("grid, n_motions", [(8, 2), (16, 1)])
@pytest.mark.parametrize("name", ["A1", "A2", "A3", "A3_scaled", "A4"])
def test_fast_equals_golden_on_every_event(name, grid, n_motions, interleave):
    ms = synthetic_motion_set(n_motions, grid, seed=11)
    image = encode_image(name, ms)
    layout = event_layout(image, interleave)
    phase1 = run_event_phase1(image, ms, layout, SIZES)
    assert phase1.events.tolist() == event_counts(layout, SIZES).tolist()
    assert phase1.events.sum() == all_events(layout, SIZES).size
    rng = np.random.default_rng(np.random.SeedSequence([grid, interleave]))
    assert_fast_equals_golden(image, ms, layout, _checked_events(image, ms, layout, SIZES, rng, 300), phase1)


@pytest.fixture(scope="module")
def jaco_small():
    from cefsim.motion_set import generate_motion_set

    return generate_motion_set("jaco2", 64, 128, 32, 5)


@pytest.mark.parametrize("interleave", [1, 4])
@pytest.mark.parametrize("name", ["A1", "A2", "A3", "A3_scaled", "A4"])
def test_fast_equals_golden_on_sampled_events_at_g32(name, interleave, jaco_small):
    """300 events with an effect (Phase 1 rows of the first 32 motions) and 100 uniform
    random events of the first 4 motions, sizes 1–4 (half as many for the octrees, whose golden decode is slow)."""
    sizes = (1, 2, 3, 4)
    image = encode_image(name, jaco_small)
    layout = event_layout(image, interleave)
    phase1 = run_event_phase1(image, jaco_small, layout, sizes, 0, 32)
    rng = np.random.default_rng(np.random.SeedSequence([32, interleave, len(name)]))
    some = all_events(layout, sizes, 0, 4)
    n = 150 if name.startswith("A3") else 300
    ids = np.concatenate([rng.choice(phase1.event, n, replace=False), rng.choice(some, n // 3, replace=False)])
    assert_fast_equals_golden(image, jaco_small, layout, ids, phase1)


@pytest.mark.parametrize(("interleave", "sizes"), [(1, (1, 2, 3, 5)), (2, (1, 2, 3, 5)), (4, (1, 2, 3, 5)),
                                                  (16, (1, 2, 3, 5)), (4, (2, 3, 4))])
def test_a2_a4_phase1_rows_equal_the_event_list_path(interleave, sizes, jaco_small):
    """run_event_phase1 enumerates A4 events in its kernel (and A2's box events with
    its own tables, at I ≥ 2 an event of flips in distinct words from its one-bit flips
    when they leave each other alone): its rows equal flip_cef over the listed candidate
    events, short rows (G = 8, I = 16: 8 words a motion), sizes 1–3, 5 included, and
    sizes without 1 (A2 then computes the one-bit flips for no row of their own)."""
    from cefsim.events.engine import flip_cef

    for name in ("A2", "A4"):
        for ms, n in ((synthetic_motion_set(3, 8, seed=5), 3), (synthetic_motion_set(2, 16, seed=6), 2), (jaco_small, 12)):
            image = encode_image(name, ms)
            layout = event_layout(image, interleave)
            p = run_event_phase1(image, ms, layout, sizes, 0, n)
            ids = candidate_events(image, ms, layout, sizes, 0, n)
            cef, cs = flip_cef(image, ms, *event_flips(layout, ids))
            keep = (cef > 0) | (cs > 0)
            assert np.array_equal(p.event, ids[keep]), (name, ms.grid)
            assert np.array_equal(p.cef, cef[keep]) and np.array_equal(p.cs_volume, cs[keep]), (name, ms.grid)
            assert p.events.tolist() == event_counts(layout, sizes, 0, n).tolist()


@pytest.mark.parametrize("interleave", [1, 2, 4])
def test_a2_phase1_shallow_tables_visit_and_agree(interleave, jaco_small, monkeypatch):
    """A2's Phase 1 with cover-level tables for level 1 only (events whose critical voxels
    lie deeper, ~60 % of swept voxels being covered twice or more, are visited instead)
    equals the full tables and the event-list path."""
    from cefsim.events import kernels
    from cefsim.events.engine import flip_cef

    sizes = (1, 2, 3)
    image = encode_image("A2", jaco_small)
    layout = event_layout(image, interleave)
    full = run_event_phase1(image, jaco_small, layout, sizes, 0, 16)
    monkeypatch.setattr(kernels, "BOX_LEVELS", 1)
    shallow = run_event_phase1(image, jaco_small, layout, sizes, 0, 16)
    ids = candidate_events(image, jaco_small, layout, sizes, 0, 16)
    cef, cs = flip_cef(image, jaco_small, *event_flips(layout, ids))
    keep = (cef > 0) | (cs > 0)
    assert full.event.size > 1000
    for p in (full, shallow):
        assert np.array_equal(p.event, ids[keep])
        assert np.array_equal(p.cef, cef[keep]) and np.array_equal(p.cs_volume, cs[keep])


def test_size_1_at_interleave_1_is_the_single_bit_phase1():
    ms = synthetic_motion_set(3, 16, seed=3)
    for name in ("A2", "A3", "A4"):
        image = encode_image(name, ms)
        layout = event_layout(image, 1)
        events = run_event_phase1(image, ms, layout, [1])
        single = run_phase1(image, ms)
        motion, row, column, size = layout.locate(events.event)
        assert np.array_equal(image.site_ids(motion, row, column), single.site)
        assert np.array_equal(events.cef, single.cef) and np.array_equal(events.cs_volume, single.cs_volume)
        assert events.events.tolist() == [single.fault_sites]
        site, cef = bit_cef(events, layout, {1: 1.0})
        assert np.array_equal(site, single.site[single.cef > 0]) and np.array_equal(cef, single.cef[single.cef > 0])


def test_shards_merge_and_round_trip():
    ms = synthetic_motion_set(5, 8, seed=2)
    image = encode_image("A2", ms)
    layout = event_layout(image, 2)
    whole = run_event_phase1(image, ms, layout, SIZES)
    parts = [run_event_phase1(image, ms, layout, SIZES, a, b) for a, b in ((0, 2), (2, 3), (3, 5))]
    merged = EventPhase1Result.merge([EventPhase1Result.from_bytes(p.to_bytes()) for p in parts])
    assert merged.to_bytes() == whole.to_bytes()
    assert whole.cef_groups(2)[1].sum() == whole.events[1]
    with pytest.raises(ParameterError):
        EventPhase1Result.merge([parts[0], parts[2]])


def test_bit_cef_averages_the_events_touching_a_bit():
    """Per bit: Σ_k share_k · mean CEF of the size-k events flipping it, checked against
    a direct enumeration on a short row layout (I = 2, A1, 3 words)."""
    ms = one_motion([v(0, 0, 0), v(1, 0, 0), v(1, 1, 0)])
    image = encode_image("A1", ms)
    layout = event_layout(image, 2)
    shares = {1: 0.7, 2: 0.2, 3: 0.1}
    phase1 = run_event_phase1(image, ms, layout, list(shares))
    site, cef = bit_cef(phase1, layout, shares)
    ids = all_events(layout, list(shares))
    effects = event_effects(image, ms, layout, ids)
    expected = {}
    for s in range(image.fault_sites):
        address, bit = divmod(s, image.word_bits)
        total = 0.0
        for k, share in shares.items():
            touching = [i for i, e in enumerate(ids) if e % 8 + 1 == k and (address, bit) in layout.flips(int(e))]
            if touching:
                total += share * np.mean([effects.cef[i] for i in touching])
        if total > 0:
            expected[s] = total
    assert site.tolist() == sorted(expected)
    assert np.allclose(cef, [expected[s] for s in site.tolist()])


# --- Phase 2 and FIT ---------------------------------------------------------------------


def _environments(grid, n, density, seed):
    rng = np.random.default_rng(seed)
    envs = [np.flatnonzero(rng.random(grid**3) < density).astype(np.int32) for _ in range(n)]
    return SimpleNamespace(
        n_environments=n,
        obstacle_indptr=np.concatenate([[0], np.cumsum([e.size for e in envs])]).astype(np.int64),
        obstacle_voxels=np.concatenate(envs),
    )


def _brute_sdc(image, ms, layout, eid, envs):
    g = golden_event_effect(image, ms, layout, eid)
    m = int(layout.locate([eid])[0][0])
    swept = ms.swept_voxels[ms.swept_indptr[m] : ms.swept_indptr[m + 1]]
    faulty = np.union1d(np.setdiff1d(swept, g.critical), g.added)
    n = 0
    for e in range(envs.n_environments):
        obstacles = envs.obstacle_voxels[envs.obstacle_indptr[e] : envs.obstacle_indptr[e + 1]]
        n += bool(np.intersect1d(obstacles, swept).size) and not np.intersect1d(obstacles, faulty).size
    return n


@pytest.mark.parametrize("name", ["A1", "A2", "A4"])
def test_event_sdc_counts_equal_brute_force(name):
    ms = synthetic_motion_set(3, 8, seed=4)
    image = encode_image(name, ms)
    layout = event_layout(image, 2)
    envs = _environments(8, 40, 0.01, 9)
    phase1 = run_event_phase1(image, ms, layout, SIZES)
    rng = np.random.default_rng(1)
    ids = np.sort(rng.choice(phase1.event, min(60, phase1.event.size), replace=False))
    counts = event_sdc_counts(image, ms, layout, ids, envs)
    assert np.array_equal(counts.event, ids)
    assert counts.sdc.tolist() == [_brute_sdc(image, ms, layout, int(e), envs) for e in ids]
    assert counts.sdc.sum() > 0


def test_p_sdc_by_size_and_fit_follow_spec_15():
    ms = synthetic_motion_set(3, 8, seed=4)
    image = encode_image("A2", ms)
    layout = event_layout(image, 1)
    envs = _environments(8, 30, 0.01, 3)
    phase1 = run_event_phase1(image, ms, layout, SIZES)
    everything = all_events(layout, SIZES)
    all_counts = event_sdc_counts(image, ms, layout, everything, envs)
    p = p_sdc_by_size(phase1, all_counts)  # events without critical space are left out
    size = everything % 8 + 1
    for i, k in enumerate(SIZES):
        exact = all_counts.sdc[size == k].sum() / (envs.n_environments * phase1.events[i])
        assert p[k]["estimate"] == pytest.approx(exact) and p[k]["ci_low"] == p[k]["ci_high"] == pytest.approx(exact)
    shares = {1: 0.9, 2: 0.08, 3: 0.02}
    fit = mcu_fit(4096, p, shares, 20.49, 3600)
    expected = 4096 / 2**20 * 20.49 * 3600 * sum(shares[k] * p[k]["estimate"] for k in SIZES)
    assert fit["fit"]["estimate"] == pytest.approx(expected)
    assert sum(f["estimate"] for f in fit["by_size"].values()) == pytest.approx(expected)
    assert mcu_fit(4096, p, {1: 1.0}, 20.49, 3600)["fit"]["estimate"] == pytest.approx(fit_rate(4096, p[1]["estimate"], 20.49, 3600))
    # a sample: same expectation structure, interval around the estimate
    sample = sample_event_rows(phase1, 20, seed=5)
    assert np.array_equal(sample, sample_event_rows(phase1, 20, seed=5))
    ps = p_sdc_by_size(phase1, event_sdc_counts(image, ms, layout, sample, envs))
    for k in SIZES:
        assert ps[k]["ci_low"] <= ps[k]["estimate"] <= ps[k]["ci_high"] and ps[k]["measured"] == min(20, ps[k]["rows"])


def test_events_parquet_by_shard_same_bytes_as_whole():
    ms = synthetic_motion_set(4, 8, seed=6)
    image = encode_image("A4", ms)
    layout = event_layout(image, 2)
    envs = _environments(8, 20, 0.02, 1)
    parts = [run_event_phase1(image, ms, layout, SIZES, a, b) for a, b in ((0, 2), (2, 4))]
    buf = io.BytesIO()
    with EventsParquetWriter(buf, ["sdc_D1"]) as writer:
        for p in parts:
            measured = event_sdc_counts(image, ms, layout, p.event[:5], envs)
            writer.write(p, layout, {"sdc_D1": measured})
    table = pq.read_table(io.BytesIO(buf.getvalue()))
    one = io.BytesIO()  # fixed row groups: written in one piece, the same bytes
    merged = EventPhase1Result.merge(parts)
    with EventsParquetWriter(one, ["sdc_D1"]) as writer:
        measured = [event_sdc_counts(image, ms, layout, p.event[:5], envs) for p in parts]
        writer.write(merged, layout, {"sdc_D1": EventSdcCounts.merge(measured)})
    assert one.getvalue() == buf.getvalue()
    assert table.column_names == ["motion", "row", "column", "size", "cef", "cs_volume", "sdc_D1"]
    whole = EventPhase1Result.merge(parts)
    ids = layout.event_ids(*(table.column(c).to_numpy() for c in ("motion", "row", "column", "size")))
    assert np.array_equal(ids, whole.event)
    assert np.array_equal(table.column("cef").to_numpy(), whole.cef)
    sdc = table.column("sdc_D1")
    assert sdc.null_count == whole.event.size - 10
    buf2 = io.BytesIO()
    write_events_parquet(buf2, whole, layout)
    assert pq.read_table(io.BytesIO(buf2.getvalue())).num_rows == whole.event.size


# --- spec -------------------------------------------------------------------------------


def test_fault_model_spec_default_keeps_todays_canonical_form():
    spec = parse_spec({})
    assert spec.fault_model.kind == "single" and spec.fault_model.shares() == {1: 1.0}
    assert "fault_model" not in spec.canonical()
    assert parse_spec({"fault_model": {"kind": "single"}}).digest() == spec.digest()
    mcu = parse_spec({"fault_model": {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": 4}})
    assert mcu.canonical()["fault_model"] == {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": 4}
    assert mcu.fault_model.shares() == {1: 0.9, 2: 0.08, 3: 0.02} and mcu.digest() != spec.digest()
    assert parse_spec({"fault_model": {"kind": "mcu"}}).fault_model.sizes == {"1": 0.9, "2": 0.08, "3": 0.02}


@pytest.mark.parametrize(
    "fault_model, field",
    [
        ({"kind": "mcu", "sizes": {"1": 0.5, "2": 0.4}}, "fault_model.sizes"),
        ({"kind": "mcu", "sizes": {"1": 0.9, "9": 0.1}}, "fault_model.sizes"),
        ({"kind": "mcu", "sizes": {"0": 1.0}}, "fault_model.sizes"),
        ({"kind": "mcu", "sizes": {"1": 1.5, "2": -0.5}}, "fault_model.sizes"),
        ({"kind": "mcu", "sizes": {}}, "fault_model.sizes"),
        ({"kind": "mcu", "interleave": 3}, "fault_model.interleave"),
        ({"kind": "mcu", "interleave": 32}, "fault_model.interleave"),
        ({"kind": "mcu", "interleave": 0}, "fault_model.interleave"),
        ({"kind": "burst"}, "fault_model.kind"),
        ({"kind": "single", "interleave": 2}, "fault_model"),
        ({"kind": "mcu", "radius": 2}, "fault_model.radius"),
    ],
)
def test_fault_model_spec_refusals_name_the_field(fault_model, field):
    with pytest.raises(ParameterError) as e:
        parse_spec({"fault_model": fault_model})
    assert e.value.field == field and e.value.allowed
