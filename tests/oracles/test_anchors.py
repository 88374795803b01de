"""Hand-computed anchors: tiny campaigns (G = 8, one motion) whose every number is worked
out in the docstring from SPEC §4–§6 and §15 alone, then asserted against the engine —
the golden path per bit, the fast Phase 1 over every bit, exhaustive Phase 2 and the
reported P(SDC-C).

Conventions used in every docstring: voxel (x, y, z) is index x + 8y + 64z (SPEC §1);
k = 3. The CEF counts faces (v, d), v ∈ C_b, whose neighbour is not in S_m ∪ A_b, the
grid boundary exposed (SPEC §5). P(SDC-C) of the campaign is Eq. 1 over every stored bit:
Σ_b (environments with SDC-C) / (stored bits · environments) (SPEC §6; exhaustive mode).
For the multi-cell model P(SDC | k) is the same sum over the N_k event sites of size k
(SPEC §15), and the campaign's figure is Σ_k share_k · P(SDC | k).
"""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import numpy as np
import pytest

from cefsim.accelerators import encode_image
from cefsim.analysis import estimate, plan_phase2, run_phase2_shard
from cefsim.analysis.event_sdc import event_sdc_counts, mcu_fit, p_sdc_by_size
from cefsim.events import event_layout, golden_event_effect, run_event_phase1
from cefsim.phase1 import fault_effects, golden_fault_effect, run_phase1

G = 8


def v(x, y, z):
    return x + G * y + G * G * z


def motion(*voxels):
    s = np.array(sorted(voxels), dtype=np.int32)
    return SimpleNamespace(grid=G, reach_m=0.9, n_motions=1, swept_indptr=np.array([0, s.size], dtype=np.int64), swept_voxels=s)


def envs(*sets):
    arrays = [np.array(sorted(e), dtype=np.int32) for e in sets]
    return SimpleNamespace(
        n_environments=len(arrays),
        obstacle_indptr=np.concatenate([[0], np.cumsum([a.size for a in arrays])]).astype(np.int64),
        obstacle_voxels=np.concatenate(arrays),
    )


def single_bit_campaign(name, ms, env, address_bits=None):
    """Every number the hand computations give, from the engine: per-bit (golden and fast)
    effects are looked up by the caller; totals here."""
    image = encode_image(name, ms, address_bits=address_bits)
    phase1 = run_phase1(image, ms)
    plan = plan_phase2("exhaustive", phase1, image, env.n_environments, seed=0, label="anchor")
    counts = run_phase2_shard(plan, image, ms, env, 0, 1, phase1)
    p = estimate(plan, phase1, counts, bits_cdm=image.fault_sites, fit_raw=20.49, reuse_n=1)["p_sdc"]["estimate"]
    # per environment: the rows' SDC-C verdicts by the golden CDM
    return SimpleNamespace(
        image=image, phase1=phase1, counts=counts, p_sdc=p,
        rows=int(phase1.site.size), cef_total=int(phase1.cef.sum()), cs_total=int(phase1.cs_volume.sum()),
        sdc_total=int(counts.sdc.sum()),
    )  # fmt: skip


def bit_effect(c, ms, address, bit):
    """(C, A, CEF, CS) of one bit; golden and fast must agree (asserted here)."""
    g = golden_fault_effect(c.image, ms, 0, address, bit)
    f = fault_effects(c.image, ms, [c.image.site_ids(0, address, bit)])
    got = (sorted(g.critical.tolist()), sorted(g.added.tolist()), int(g.cef), int(g.cs_volume))
    assert got == (f.critical(0).tolist(), f.added(0).tolist(), int(f.cef[0]), int(f.cs_volume[0]))
    return got


def test_a1_two_adjacent_voxels():
    """A1, S = {(0,0,0), (1,0,0)}: words 0 and 1 (9 bits each: x 0–2, y 3–5, z 6–8), 18 bits.

    Every flip moves one register's voxel, so C_b = {that voxel}, CS = 1 for all 18 bits.
    Word 0 ((0,0,0)): bit 0 → (1,0,0), already stored: A = ∅; its +x face touches S → CEF 5.
    Bits 1, 2 → (2,0,0), (4,0,0): not neighbours, CEF 5 (+x still covered by S). Bit 3 →
    (0,1,0) ∈ A covers the +y face: CEF 4; bits 4, 5 → (0,2,0), (0,4,0): 5. Bit 6 → (0,0,1)
    covers +z: 4; bits 7, 8: 5. Word 0 sums 5+5+5+4+5+5+4+5+5 = 43. Word 1 ((1,0,0)) is the
    mirror: bit 0 → (0,0,0) ∈ S (A = ∅, CEF 5), bits 1, 2 → (3,0,0), (5,0,0): 5; bit 3 →
    (1,1,0): 4; bits 4, 5: 5; bit 6 → (1,0,1): 4; bits 7, 8: 5 → 43. Σ CEF = 86, Σ CS = 18,
    18 Phase-1 rows.

    Environments E1 = {(0,0,0)}, E2 = {(1,0,0), (1,1,0)}, E3 = {(7,7,7)}.
    E1 ∩ S ≠ ∅; S'_b lacks (0,0,0) exactly for the 9 word-0 bits (word 1 keeps it) → 9.
    E2 ∩ S = {(1,0,0)}: word-0 flips keep (1,0,0) → none; word-1 flips lose it and S'_b =
    {(0,0,0), v'} misses E2 unless v' = (1,1,0) (bit 3) → 8. E3 ∩ S = ∅ → 0.
    Σ SDC-C = 17, P(SDC-C) = 17 / (18 · 3) = 17/54.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = single_bit_campaign("A1", ms, envs({v(0, 0, 0)}, {v(1, 0, 0), v(1, 1, 0)}, {v(7, 7, 7)}))
    assert c.image.fault_sites == 18
    assert bit_effect(c, ms, 0, 0) == ([v(0, 0, 0)], [], 5, 1)
    assert bit_effect(c, ms, 0, 3) == ([v(0, 0, 0)], [v(0, 1, 0)], 4, 1)
    assert bit_effect(c, ms, 1, 1) == ([v(1, 0, 0)], [v(3, 0, 0)], 5, 1)
    assert bit_effect(c, ms, 1, 6) == ([v(1, 0, 0)], [v(1, 0, 1)], 4, 1)
    assert (c.rows, c.cef_total, c.cs_total, c.sdc_total) == (18, 86, 18, 17)
    # Eq. 1 from the engine's exhaustive counts; estimate()'s figure: the test below
    assert c.sdc_total / (c.image.fault_sites * 3) == pytest.approx(float(Fraction(17, 54)), rel=1e-12)


def test_a1_two_adjacent_voxels_reported_p_sdc():
    """The P(SDC-C) estimate() reports for the campaign of test_a1_two_adjacent_voxels:
    17/54 by hand (every bit has CEF 4 or 5, so the CEF-0 group has no bits). This anchor
    found exhaustive group_estimates dividing by the empty CEF-0 group's bits: 0/0 = NaN,
    and 0 · NaN poisoned Eq. 1."""
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = single_bit_campaign("A1", ms, envs({v(0, 0, 0)}, {v(1, 0, 0), v(1, 1, 0)}, {v(7, 7, 7)}))
    assert c.p_sdc == pytest.approx(float(Fraction(17, 54)), rel=1e-12)


def test_a2_one_box():
    """A2, S = {(0,0,0), (1,0,0)}: one box (0,0,0)–(1,0,0), one 18-bit word (x1 0–2, y1 3–5,
    z1 6–8, x2 9–11, y2 12–14, z2 15–17).

    x1 bit 0: x1 = 1, box (1,0,0) alone: C = {(0,0,0)}, its +x face touches S → CEF 5.
    x1 bits 1, 2 (x1 = 2, 4 > x2 = 1), y1 bits 3–5, z1 bits 6–8 (min above max): the box
    covers nothing, C = S; each voxel has 5 exposed faces (the shared face's neighbour is in
    S) → CEF 10, CS 2, eight bits. x2 bit 9: x2 = 0, C = {(1,0,0)}, CEF 5. x2 bits 10, 11
    (x2 = 3, 5), y2 bits 12–14, z2 bits 15–17 grow the box: C = ∅ (A ≠ ∅), no row.
    Σ CEF = 5 + 8·10 + 5 = 90, Σ CS = 1 + 16 + 1 = 18, 10 rows.

    E1 = {(0,0,0)}: lost by bit 0 and bits 1–8 → 9. E2 = {(1,0,0)}: lost by bits 1–8 and
    bit 9 → 9 (no A2 single flip both shrinks and grows, so S'_b ⊆ S when C ≠ ∅).
    E3 = {(5,5,5)}: misses S → 0. P(SDC-C) = 18 / (18 · 3) = 1/3.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = single_bit_campaign("A2", ms, envs({v(0, 0, 0)}, {v(1, 0, 0)}, {v(5, 5, 5)}))
    assert c.image.fault_sites == 18 and c.image.words.tolist() == [1 << 9]
    assert bit_effect(c, ms, 0, 0) == ([v(0, 0, 0)], [], 5, 1)
    assert bit_effect(c, ms, 0, 4) == ([v(0, 0, 0), v(1, 0, 0)], [], 10, 2)
    assert bit_effect(c, ms, 0, 9) == ([v(1, 0, 0)], [], 5, 1)
    assert bit_effect(c, ms, 0, 10) == ([], [v(2, 0, 0), v(3, 0, 0)], 0, 0)
    assert (c.rows, c.cef_total, c.cs_total, c.sdc_total) == (10, 90, 18, 18)
    assert c.p_sdc == pytest.approx(1 / 3, rel=1e-12)


@pytest.mark.parametrize("name", ["A3", "A3_scaled"])
@pytest.mark.parametrize("a, lost_bits", [(8, 17), (9, 19)])
def test_a3_one_voxel(name, a, lost_bits):
    """A3 / A3_scaled (same words), S = {(0,0,0)}, address width a (2^a entries of 16 + a bits).

    Breadth-first tree: entry 0 (root, cube [0,8)³) octant 0 partial (bit 0), next 1;
    entry 1 (cube [0,4)³) octant 0 partial, next 2; entry 2 (cube [0,2)³) octant 0 = the
    voxel, full flag only (bit 1), next 0. Words 0x10001, 0x20001, 0x2; the rest zero.

    Bits whose flip loses (0,0,0) (C = {(0,0,0)}, A = ∅: three boundary faces and three
    uncovered neighbours → CEF 6 each):
    - entry 0: bit 0 (octant 0 empty); next_addr bits 17 … 15+a: next = 1 ^ 2^j = 3, 5, 9, …
      — all unused zero entries, so octant 0 reads as empty (a bits − 1). Bit 16 (next = 0)
      loses nothing: octant 0 then descends into entry 0 itself at cube [0,4)³, again into
      entry 0 at [0,2)³, where octant 0 is partial at one voxel → (0,0,0) is still in.
    - entry 1: bit 0; next bit 16 (next = 3, zero); next bits 18 … 15+a (6, 10, 18, …: zero).
      Bit 17 (next = 0) reads the root word at [0,2)³: partial one-voxel octant 0 → kept.
      (a bits − 1 again.)
    - entry 2: bit 1 (full flag cleared → empty). Bit 0 makes status 3 (full wins: no
      change); other octants' flags only add a voxel; next_addr is never read.
    Flags of other octants of entries 0 and 1 only add space (entry 0 bit 3: octant 1
    full adds [4,8)×[0,4)×[0,4), 64 voxels). Unused entries are never read.
    Lost bits: 2·(1 + (a − 1)) + 1 = 2a + 1: 17 at a = 8, 19 at a = 9. Σ CEF = 6·(2a + 1),
    Σ CS = 2a + 1, as many rows.

    E1 = {(0,0,0)}: every lost bit → 2a + 1. E2 = {(1,0,0)} misses S → 0.
    P(SDC-C) = (2a + 1) / (2^a · (16 + a) · 2): 17/12288 at a = 8, 19/25600 at a = 9.
    """
    ms = motion(v(0, 0, 0))
    c = single_bit_campaign(name, ms, envs({v(0, 0, 0)}, {v(1, 0, 0)}), address_bits=a)
    wb = 16 + a
    assert c.image.fault_sites == (1 << a) * wb
    assert c.image.words[:4].tolist() == [0x10001, 0x20001, 0x2, 0]
    assert bit_effect(c, ms, 0, 16) == ([], [], 0, 0)
    assert bit_effect(c, ms, 1, 17) == ([], [], 0, 0)
    assert bit_effect(c, ms, 0, 17) == ([v(0, 0, 0)], [], 6, 1)
    added = sorted(v(x, y, z) for x in range(4, 8) for y in range(4) for z in range(4))
    assert bit_effect(c, ms, 0, 3) == ([], added, 0, 0)
    assert (c.rows, c.cef_total, c.cs_total, c.sdc_total) == (lost_bits, 6 * lost_bits, lost_bits, lost_bits)
    assert c.p_sdc == pytest.approx(lost_bits / ((1 << a) * wb * 2), rel=1e-12)


def test_a3_full_flag_on_a_partial_octant_moves_its_siblings_child():
    """A3 (a = 8), S = {(0,0,0), (5,0,0)}; one bit, where SPEC §4's r ("octants before o
    whose partial flag is set and full flag clear") matters.

    Breadth-first tree: entry 0 root, octants 0 ([0,4)³) and 1 ([4,8)×[0,4)²) partial →
    status 0b101, next 1 (0x10005); entry 1 = octant 0 of the root, its octant 0 ([0,2)³)
    partial, next 3 (0x30001); entry 2 = octant 1 of the root, its octant 0 ([4,6)×[0,2)²)
    partial, next 4 (0x40001); entry 3 ([0,2)³): octant 0 = (0,0,0) full (0x2); entry 4
    ([4,6)×[0,2)²): octant 1 = (5,0,0) full (0x8).

    Flip bit 1 of entry 0: octant 0 of the root gets status 3 — the full flag wins, so
    [0,4)³ is in the space — and no longer counts in r, so octant 1's child is
    (next 1 + r 0) = entry 1 instead of entry 2. Entry 1 read at cube [4,8)×[0,4)²: its
    octant 0 is partial, child (3 + 0) = entry 3 read at [4,6)×[0,2)²: octant 0 full →
    (4,0,0). S' = [0,4)³ ∪ {(4,0,0)}: C = {(5,0,0)}, A = the 63 other voxels of [0,4)³
    plus (4,0,0) (64). CEF of (5,0,0): −x is (4,0,0) ∈ A; +x (6,0,0), +y, +z uncovered;
    −y, −z on the boundary → 5. CS 1.
    SDC-C: E1 = {(5,0,0)} yes; E2 = {(5,0,0), (1,1,1)} no ((1,1,1) ∈ A) → P(SDC | b) = 1/2.
    """
    ms = motion(v(0, 0, 0), v(5, 0, 0))
    c = single_bit_campaign("A3", ms, envs({v(5, 0, 0)}, {v(5, 0, 0), v(1, 1, 1)}))
    assert c.image.words[:6].tolist() == [0x10005, 0x30001, 0x40001, 0x2, 0x8, 0]
    added = sorted([u for u in (v(x, y, z) for x in range(4) for y in range(4) for z in range(4)) if u != 0] + [v(4, 0, 0)])
    assert bit_effect(c, ms, 0, 1) == ([v(5, 0, 0)], added, 5, 1)
    site = int(c.image.site_ids(0, 0, 1))
    row = int(np.searchsorted(c.counts.site, site))
    assert c.counts.site[row] == site and int(c.counts.sdc[row]) == 1


def test_a4_two_voxels():
    """A4, S = {(0,0,0), (1,0,0)} = voxels 0 and 1: 8 words of 64 bits, 512 bits; word 0 bits
    0 and 1 set.

    Bit 0: C = {(0,0,0)}, A = ∅, CEF 5 (+x touches S); bit 1: C = {(1,0,0)}, CEF 5. Every
    other bit adds its voxel: C = ∅. Σ CEF = 10, Σ CS = 2, 2 rows.
    E1 = {(0,0,0)}: bit 0 → 1. E2 = {(0,0,0), (1,0,0)}: one bit loses only one of them → 0.
    E3 = {(1,0,0), (5,5,5)}: bit 1 (S' = {(0,0,0)}) → 1; the bit of (5,5,5) adds it, no loss.
    P(SDC-C) = 2 / (512 · 3) = 1/768.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = single_bit_campaign("A4", ms, envs({v(0, 0, 0)}, {v(0, 0, 0), v(1, 0, 0)}, {v(1, 0, 0), v(5, 5, 5)}))
    assert c.image.fault_sites == 512 and c.image.words.tolist() == [3] + [0] * 7
    assert bit_effect(c, ms, 0, 1) == ([v(1, 0, 0)], [], 5, 1)
    assert bit_effect(c, ms, v(5, 5, 5) // 64, v(5, 5, 5) % 64) == ([], [v(5, 5, 5)], 0, 0)
    assert (c.rows, c.cef_total, c.cs_total, c.sdc_total) == (2, 10, 2, 2)
    assert c.p_sdc == pytest.approx(1 / 768, rel=1e-12)


# --- multi-cell upsets (SPEC §15) -------------------------------------------------------


def mcu_campaign(name, ms, env, interleave, sizes, shares):
    image = encode_image(name, ms)
    layout = event_layout(image, interleave)
    phase1 = run_event_phase1(image, ms, layout, sizes)
    measured = phase1.event[phase1.cs_volume > 0]  # every event that can give SDC-C
    counts = event_sdc_counts(image, ms, layout, measured, env)
    by_size = p_sdc_by_size(phase1, counts)
    p = mcu_fit(image.fault_sites, by_size, shares, 20.49, 1)["p_sdc"]["estimate"]
    rows = {int(k): phase1.event[phase1.size == k] for k in sizes}
    return SimpleNamespace(image=image, layout=layout, phase1=phase1, counts=counts, by_size=by_size, p_sdc=p, rows=rows)


def event_effect(c, ms, row, column, size):
    e = int(c.layout.event_ids(0, row, column, size))
    g = golden_event_effect(c.image, ms, c.layout, e)
    i = int(np.searchsorted(c.phase1.event, e))
    found = i < c.phase1.event.size and c.phase1.event[i] == e
    got = (sorted(g.critical.tolist()), sorted(g.added.tolist()), int(g.cef), int(g.cs_volume))
    assert (int(c.phase1.cef[i]), int(c.phase1.cs_volume[i])) == got[2:] if found else got[2:] == (0, 0)
    return got


def test_mcu_a4_interleave_1():
    """A4, S = {(0,0,0), (1,0,0)} (word 0 bits 0, 1), I = 1, sizes 1 and 2 (shares 3/4, 1/4).

    I = 1: a row is one word, 64 columns = its bits. N_1 = 512; N_2 = 8 rows · 63 starts
    = 504. Size 1 is the single-bit model: rows at bits 0 and 1 (CEF 5 each).
    Size 2 with C ≠ ∅: column 0 (bits 0, 1: C = S, A = ∅, CEF 5 + 5 = 10, CS 2) and column 1
    (bits 1, 2: C = {(1,0,0)}, A = {(2,0,0)}: −x touches S, +x touches A → CEF 4, CS 1).
    E1 = {(0,0,0)}, E2 = {(1,0,0)}, E3 = {(1,0,0), (2,0,0)}.
    Size 1: bit 0 (S' = {(1,0,0)}): E1 only; bit 1 (S' = {(0,0,0)}): E2 and E3 → 3;
    P(SDC | 1) = 3 / (512 · 3) = 1/512.
    Size 2: column 0 (S' = ∅): E1, E2, E3 → 3; column 1 (S' = {(0,0,0), (2,0,0)}): E2 only
    → 1; P(SDC | 2) = 4 / (504 · 3) = 1/378.
    P(SDC-C) = 3/4 · 1/512 + 1/4 · 1/378.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = mcu_campaign("A4", ms, envs({v(0, 0, 0)}, {v(1, 0, 0)}, {v(1, 0, 0), v(2, 0, 0)}), 1, [1, 2], {1: 0.75, 2: 0.25})
    assert c.phase1.events.tolist() == [512, 504]
    assert event_effect(c, ms, 0, 0, 2) == ([v(0, 0, 0), v(1, 0, 0)], [], 10, 2)
    assert event_effect(c, ms, 0, 1, 2) == ([v(1, 0, 0)], [v(2, 0, 0)], 4, 1)
    assert [c.rows[1].size, c.rows[2].size] == [2, 2]
    assert c.phase1.cef.tolist() == [5, 10, 5, 4]  # (bit 0, size 1), (0, 2), (1, 1), (1, 2) in id order
    assert c.counts.sdc.tolist() == [1, 3, 2, 1]
    assert c.by_size[1]["estimate"] == pytest.approx(1 / 512, rel=1e-12)
    assert c.by_size[2]["estimate"] == pytest.approx(1 / 378, rel=1e-12)
    assert c.p_sdc == pytest.approx(0.75 / 512 + 0.25 / 378, rel=1e-12)


def test_mcu_a4_interleave_2():
    """A4, S = {(0,0,0), (1,0,0)}, I = 2, size 2.

    Rows hold words (0, 1), (2, 3), …: 4 rows of 128 columns; column c of row r is bit
    c div 2 of word 2r + c mod 2, i.e. voxel 64·(2r + c mod 2) + c div 2. Row 0: column 0 =
    voxel 0 (0,0,0), 1 = voxel 64 (0,0,1), 2 = voxel 1 (1,0,0), 3 = voxel 65 (1,0,1).
    N_2 = 4 · 127 = 508. Events with C ≠ ∅ are those covering column 0 or 2 of row 0:
    - column 0: loses (0,0,0), adds (0,0,1): +x touches S, +z touches A → CEF 4;
    - column 1: adds (0,0,1), loses (1,0,0): only −x touches S → CEF 5;
    - column 2: loses (1,0,0), adds (1,0,1): −x (S) and +z (A) covered → CEF 4.
    Σ CEF = 13, Σ CS = 3, 3 rows.
    E1 = {(0,0,0)}, E2 = {(1,0,0)}, E3 = {(1,0,0), (0,0,1)}: column 0 (S' = {(1,0,0),
    (0,0,1)}): E1 → 1; column 1 (S' = {(0,0,0), (0,0,1)}): E2 (E3 meets the added (0,0,1))
    → 1; column 2 (S' = {(0,0,0), (1,0,1)}): E2, E3 → 2. P(SDC | 2) = 4 / (508 · 3) = 1/381.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0))
    c = mcu_campaign("A4", ms, envs({v(0, 0, 0)}, {v(1, 0, 0)}, {v(1, 0, 0), v(0, 0, 1)}), 2, [2], {2: 1.0})
    assert c.phase1.events.tolist() == [508]
    assert event_effect(c, ms, 0, 0, 2) == ([v(0, 0, 0)], [v(0, 0, 1)], 4, 1)
    assert event_effect(c, ms, 0, 1, 2) == ([v(1, 0, 0)], [v(0, 0, 1)], 5, 1)
    assert event_effect(c, ms, 0, 2, 2) == ([v(1, 0, 0)], [v(1, 0, 1)], 4, 1)
    assert (c.phase1.cef.tolist(), c.phase1.cs_volume.tolist()) == ([4, 5, 4], [1, 1, 1])
    assert c.counts.sdc.tolist() == [1, 1, 2]
    assert c.by_size[2]["estimate"] == pytest.approx(1 / 381, rel=1e-12)
    assert c.p_sdc == pytest.approx(1 / 381, rel=1e-12)


def test_mcu_a1_one_voxel():
    """A1, S = {(0,0,0)} (one 9-bit word, value 0), I = 1, sizes 2 and 3 (shares 1/2, 1/2).

    N_2 = 8 (columns 0–7), N_3 = 7. Each event sets k adjacent bits of the word, so the
    voxel moves to a value with ≥ 2 bits set — never a face neighbour (1, 8, 64 have one
    bit). So C = {(0,0,0)}, A = {v'}, CEF 6 for every event: Σ CEF 48 (size 2), 42 (size 3).
    E1 = {(0,0,0)}: every event (8 + 7). E2 = {(0,0,0), (3,0,0)}: (3,0,0) = bits 0, 1, the
    size-2 event at column 0 lands on it → 7 + 7. E3 = {(1,1,1)} misses S → 0.
    P(SDC | 2) = 15 / (8 · 3) = 5/8; P(SDC | 3) = 14 / (7 · 3) = 2/3; P(SDC-C) = 5/16 + 1/3.
    """
    ms = motion(v(0, 0, 0))
    c = mcu_campaign("A1", ms, envs({v(0, 0, 0)}, {v(0, 0, 0), v(3, 0, 0)}, {v(1, 1, 1)}), 1, [2, 3], {2: 0.5, 3: 0.5})
    assert c.phase1.events.tolist() == [8, 7]
    assert event_effect(c, ms, 0, 0, 2) == ([0], [v(3, 0, 0)], 6, 1)
    assert event_effect(c, ms, 0, 2, 2) == ([0], [v(4, 1, 0)], 6, 1)  # bits 2 (x = 4) and 3 (y = 1)
    size = c.phase1.size
    assert (int(c.phase1.cef[size == 2].sum()), int(c.phase1.cef[size == 3].sum())) == (48, 42)
    assert int(c.counts.sdc.sum()) == 29
    assert c.by_size[2]["estimate"] == pytest.approx(5 / 8, rel=1e-12)
    assert c.by_size[3]["estimate"] == pytest.approx(2 / 3, rel=1e-12)
    assert c.p_sdc == pytest.approx(5 / 16 + 1 / 3, rel=1e-12)


def test_mcu_short_last_row_event_sites():
    """A1 with three voxels (three 9-bit words) at I = 2: row 0 holds words 0 and 1 (18
    columns), row 1 only word 2, whose bits sit at the even columns 0, 2, …, 16 (column c
    exists iff c mod 2 < 1). Size 1: 18 + 9 = 27 sites. Size 2: row 0 has starts 0–16 (17);
    in row 1 every pair of adjacent columns has an odd one → 0; N_2 = 17. Size 3: row 0
    starts 0–15 → 16. Every A1 event moves a register, so each event has C ≠ ∅ and a row —
    but one: the size-2 event at column 0 of row 0 flips bit 0 (x) of words 0 and 1, which
    turns (0,0,0) into (1,0,0) and (1,0,0) into (0,0,0): the registers swap, S' = S, and it
    has no row → 27 + 17 + 16 − 1 = 59 rows.
    """
    ms = motion(v(0, 0, 0), v(1, 0, 0), v(2, 0, 0))
    image = encode_image("A1", ms)
    layout = event_layout(image, 2)
    phase1 = run_event_phase1(image, ms, layout, [1, 2, 3])
    assert phase1.events.tolist() == [27, 17, 16]
    _, row, column, size = layout.locate(phase1.event)
    assert sorted(column[(row == 1) & (size == 1)].tolist()) == list(range(0, 18, 2))
    assert phase1.event.size == 59 and (phase1.cs_volume >= 1).all()
    assert int(layout.event_ids(0, 0, 0, 2)) not in set(phase1.event.tolist())
