"""Phase 1: the fast engine equals the golden path (Algorithm 1) bit for bit."""

import io
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from cefsim.accelerators import ACCELERATORS, access_counts, encode_image, get_accelerator
from cefsim.phase1 import (
    Phase1Result,
    cef_fractions,
    fault_effects,
    golden_fault_effect,
    phase1_summary,
    run_phase1,
    write_bits_parquet,
)
from cefsim.synthetic import synthetic_motion_set


def one_motion(voxels, grid=8):
    voxels = np.asarray(sorted(voxels), dtype=np.int32)
    return SimpleNamespace(grid=grid, reach_m=0.9, n_motions=1, swept_indptr=np.array([0, voxels.size]), swept_voxels=voxels)


def v(x, y, z, grid=8):
    return x + grid * y + grid * grid * z


def assert_fast_equals_golden(image, ms, sites, phase1):
    """fault_effects and run_phase1 agree with golden_fault_effect on every site."""
    effects = fault_effects(image, ms, sites)
    assert np.array_equal(effects.site, np.unique(sites))
    motion, address, bit = image.locate(effects.site)
    row = np.searchsorted(phase1.site, effects.site)
    has_row = (row < phase1.site.size) & (phase1.site[np.minimum(row, phase1.site.size - 1)] == effects.site)
    for i in range(len(effects)):
        g = golden_fault_effect(image, ms, int(motion[i]), int(address[i]), int(bit[i]))
        where = (int(motion[i]), int(address[i]), int(bit[i]))
        assert np.array_equal(effects.critical(i), g.critical), where
        assert np.array_equal(effects.added(i), g.added), where
        assert (effects.cef[i], effects.cs_volume[i]) == (g.cef, g.cs_volume), where
        expected_row = (phase1.cef[row[i]], phase1.cs_volume[row[i]]) if has_row[i] else (0, 0)
        assert expected_row == (g.cef, g.cs_volume), where
        assert has_row[i] == (g.cef > 0 or g.cs_volume > 0), where


@pytest.mark.parametrize("grid, n_motions", [(8, 3), (16, 2)])
@pytest.mark.parametrize("name", ["A1", "A2", "A3", "A4"])
def test_fast_equals_golden_on_every_bit(name, grid, n_motions):
    ms = synthetic_motion_set(n_motions, grid, seed=7)
    image = encode_image(name, ms)
    phase1 = run_phase1(image, ms)
    assert phase1.fault_sites == image.fault_sites
    assert_fast_equals_golden(image, ms, np.arange(image.fault_sites), phase1)


@pytest.fixture(scope="module")
def large_set():
    return synthetic_motion_set(1024, 32, seed=21)


@pytest.mark.parametrize("name", ACCELERATORS)
def test_fast_equals_golden_on_random_bits_at_g32(name, large_set):
    """10,000 uniform random bits, plus 2,000 among those with an effect (for A3/A4 the
    uniform ones mostly hit unused entries and empty voxels)."""
    image = encode_image(name, large_set)
    phase1 = run_phase1(image, large_set)
    rng = np.random.default_rng(np.random.SeedSequence([4, ACCELERATORS.index(name)]))
    sites = np.concatenate([rng.choice(image.fault_sites, 10_000, replace=False), rng.choice(phase1.site, 2_000)])
    assert_fast_equals_golden(image, large_set, sites, phase1)


# --- SPEC worked examples (paper Fig. 2), hand-computed -------------------------------

L_SHAPE = [v(0, 0, 0), v(1, 0, 0), v(0, 1, 0)]  # A2 boxes: (0,0,0)-(1,0,0) and (0,0,0)-(0,1,0)


def hand_effect(name, voxels, address, bit):
    ms = one_motion(voxels)
    image = encode_image(name, ms)
    site = image.site_ids(0, address, bit)
    fast = fault_effects(image, ms, [site])
    golden = golden_fault_effect(image, ms, 0, address, bit)
    assert np.array_equal(fast.critical(0), golden.critical) and np.array_equal(fast.added(0), golden.added)
    assert (fast.cef[0], fast.cs_volume[0]) == (golden.cef, golden.cs_volume)
    return golden


def test_a2_box_corner_flip_exposes_one_voxel():
    """x2 of box 0 drops from 1 to 0 (bit 3k = 9): (1,0,0) is left uncovered; its faces
    -y, +y, -z, +z, +x are exposed, -x touches (0,0,0) ∈ S_m → CEF 5 (Fig. 2c)."""
    e = hand_effect("A2", L_SHAPE, 0, 9)
    assert e.critical.tolist() == [v(1, 0, 0)] and e.added.size == 0 and e.cef == 5 and e.cs_volume == 1


def test_a2_flip_masked_by_an_overlapping_box():
    """y1 of box 1 rises to 1 (bit k = 3): (0,0,0) leaves box 1 but box 0 still covers it (Fig. 2d)."""
    e = hand_effect("A2", L_SHAPE, 1, 3)
    assert e.critical.size == 0 and e.added.size == 0 and e.cef == 0


def test_a2_growing_flip_only_adds_space():
    """y2 of box 1 goes 1 → 3 (bit 4k + 1 = 13): A_b = {(0,2,0), (0,3,0)}, no critical space."""
    e = hand_effect("A2", L_SHAPE, 1, 13)
    assert e.critical.size == 0 and e.added.tolist() == [v(0, 2, 0), v(0, 3, 0)] and e.cef == 0


CUBE_AND_VOXEL = [v(x, y, z) for x in range(2) for y in range(2) for z in range(2)] + [v(2, 0, 0)]
# A3 entries: 0 root (octant 0 partial, next 1); 1 cube [0,4)³ (octant 0 full, octant 1
# partial, next 2); 2 cube at (2,0,0) (octant 0 = voxel (2,0,0) full).


def test_a3_status_flip_empties_an_octant():
    """Full flag of octant 0 of entry 1 (bit 1) cleared: the 2×2×2 cube is lost. Its 24
    outer faces are exposed except the one touching (2,0,0) → CEF 23 (Fig. 2f)."""
    e = hand_effect("A3", CUBE_AND_VOXEL, 1, 1)
    assert e.critical.tolist() == sorted(CUBE_AND_VOXEL[:8]) and e.added.size == 0
    assert e.cef == 23 and e.cs_volume == 8


def test_a3_false_positive_has_cef_zero():
    """Full flag of octant 1 of entry 2 (bit 3) set: voxel (3,0,0) is added, nothing lost (Fig. 2g)."""
    e = hand_effect("A3", CUBE_AND_VOXEL, 2, 3)
    assert e.critical.size == 0 and e.added.tolist() == [v(3, 0, 0)] and e.cef == 0


def test_a3_next_addr_flip_points_into_an_unused_entry():
    """next_addr of entry 1 goes 2 → 3 (bit 16): the child of octant 1 is the zero entry 3,
    so (2,0,0) is lost; faces +x, -y, +y, -z, +z exposed → CEF 5."""
    e = hand_effect("A3", CUBE_AND_VOXEL, 1, 16)
    assert e.critical.tolist() == [v(2, 0, 0)] and e.added.size == 0 and e.cef == 5


def test_a3_new_partial_octant_reuses_a_sibling_pointer():
    """Partial flag of root octant 1 (bit 2) set: its child is (next 1 + r 1) = entry 2,
    decoded in the cube at (4,0,0) of side 4: its full octant 0 adds [4,6)×[0,2)×[0,2)."""
    e = hand_effect("A3", CUBE_AND_VOXEL, 0, 2)
    expected = sorted(v(x, y, z) for x in (4, 5) for y in (0, 1) for z in (0, 1))
    assert e.critical.size == 0 and e.added.tolist() == expected and e.cef == 0


def test_a1_flip_to_a_neighbour_covers_the_shared_face():
    """Voxel (0,0,0) alone; x bit 0 moves it to (1,0,0) ∉ S_m: the face toward it is covered."""
    e = hand_effect("A1", [v(0, 0, 0)], 0, 0)
    assert e.critical.tolist() == [0] and e.added.tolist() == [1] and e.cef == 5


# --- results ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ACCELERATORS)
def test_shards_merge_to_the_unsharded_result(name):
    ms = synthetic_motion_set(50, 16, seed=9)
    image = encode_image(name, ms)
    whole = run_phase1(image, ms)
    parts = [run_phase1(image, ms, a, b) for a, b in [(0, 7), (7, 7), (7, 31), (31, 50)]]
    merged = Phase1Result.merge(parts)
    for got in (merged, Phase1Result.from_bytes(merged.to_bytes())):
        assert (got.accelerator, got.word_bits, got.fault_sites, got.motions) == (name, image.word_bits, image.fault_sites, (0, 50))
        for field in ("site", "cef", "cs_volume"):
            assert np.array_equal(getattr(got, field), getattr(whole, field))
    with pytest.raises(ValueError, match="parts"):
        Phase1Result.merge([parts[2], parts[0]])


def test_cef_groups_summary_and_fractions():
    ms = synthetic_motion_set(20, 16, seed=1)
    image = encode_image("A4", ms)
    phase1 = run_phase1(image, ms)
    values, counts = phase1.cef_groups()
    assert values[0] == 0 and counts.sum() == image.fault_sites and np.all(np.diff(values) > 0)
    assert counts[0] == image.fault_sites - np.count_nonzero(phase1.cef)
    summary = phase1_summary(phase1)
    assert summary["fault_sites"] == image.fault_sites == 20 * 16**3
    assert sum(g["bits"] for g in summary["cef_groups"]) == image.fault_sites
    fractions = cef_fractions(phase1)
    assert fractions["cef_0"] == counts[0] / image.fault_sites and fractions["cef_0"] > 0.99


def test_bits_parquet_rows_order_and_nullable_sdc():
    ms = synthetic_motion_set(12, 16, seed=4)
    image = encode_image("A2", ms)
    phase1 = run_phase1(image, ms)
    measured = phase1.site[::3]
    extra = np.setdiff1d(np.arange(image.fault_sites), phase1.site)[:1]  # no CEF, reported faulting
    sdc = SimpleNamespace(site=np.concatenate([extra, measured[::-1]]), sdc=np.concatenate([[2], np.arange(measured.size)[::-1]]))
    buf = io.BytesIO()
    write_bits_parquet(buf, phase1, image, {"sdc_D1": sdc})
    table = pq.read_table(io.BytesIO(buf.getvalue()))
    assert table.column_names == ["motion", "address", "bit", "cef", "cs_volume", "sdc_D1"]
    rows = np.sort(np.concatenate([phase1.site, extra]))
    assert table.num_rows == rows.size
    got = image.site_ids(table["motion"].to_numpy(), table["address"].to_numpy(), table["bit"].to_numpy())
    assert np.array_equal(got, rows)
    col = table["sdc_D1"]
    assert col.null_count == rows.size - measured.size - 1
    at = np.searchsorted(rows, measured)
    assert np.array_equal(col.to_numpy(zero_copy_only=False)[at], np.arange(measured.size))
    plain = io.BytesIO()
    write_bits_parquet(plain, phase1, image)
    assert pq.read_table(io.BytesIO(plain.getvalue())).num_rows == phase1.site.size


@pytest.mark.parametrize("name", ["A1", "A2", "A3", "A3_scaled", "A4"])
def test_count_reads_is_what_collision_vector_counts(name):
    ms = synthetic_motion_set(6, 16, seed=4)
    image = encode_image(name, ms)
    acc = get_accelerator(name)
    rng = np.random.default_rng(5)
    for m in range(image.n_motions):
        words = image.words[image.indptr[m] : image.indptr[m + 1]]
        obstacles = rng.choice(16**3, size=int(rng.integers(1, 300)), replace=False)
        counted, measured = np.zeros(words.size, np.int64), np.zeros(words.size, np.int64)
        acc.count_reads(words, 16, obstacles, counted)
        acc.collision_vector(words, 16, obstacles, measured)
        assert np.array_equal(counted, measured) and measured.any()


def test_access_counts():
    ms = synthetic_motion_set(6, 16, seed=3)
    sizes = np.diff(ms.swept_indptr)
    assert (access_counts(encode_image("A1", ms), ms) == 1).all()
    image = encode_image("A3", ms)
    reads = access_counts(image, ms)
    assert np.array_equal(reads[image.indptr[:-1]], sizes)  # every traversal reads the root
    assert (reads.reshape(6, 256)[:, 1:] <= sizes[:, None]).all()


@pytest.mark.parametrize("a", [9, 12])
@pytest.mark.parametrize("name", ["A3", "A3_scaled"])
def test_fast_equals_golden_at_a_wider_address(name, a):
    """Every bit of every entry the traversal reaches (next_addr's upper bits included:
    pointers now wrap modulo 2^a), plus 300 bits of unused entries."""
    from cefsim.accelerators import accelerator_of, motion_slice

    ms = synthetic_motion_set(2, 16, seed=7)
    image = encode_image(name, ms, address_bits=a)
    assert image.word_bits == 16 + a
    phase1 = run_phase1(image, ms)
    acc = accelerator_of(image)
    part = motion_slice(image, ms, 0, 2)
    reached = acc.candidate_sites(part, acc.fault_context(part))
    unused = np.setdiff1d(np.arange(image.fault_sites), reached)
    rng = np.random.default_rng(np.random.SeedSequence([a, 16]))
    assert np.any(image.locate(phase1.site)[2] >= 24)  # flips of the wide address bits have effects
    assert_fast_equals_golden(image, ms, np.concatenate([reached, rng.choice(unused, 300, replace=False)]), phase1)
