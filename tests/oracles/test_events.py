"""Multi-cell events (SPEC §15) against the naive oracles of :mod:`tests.oracles.naive`.

Per accelerator (A3 at address width 8, the width the event golden path models),
hypothesis draws small random motion sets, an interleave I ∈ {1, 2, 4} and one to three
event sizes from 1–8. The naive oracle lays the words out in rows as §15 reads (bit j
of the word at address r·I + i at column j·I + i; a k-cell event covers columns
c … c+k−1 of a row, inside it and on words that exist) and enumerates every event site.
It must agree with the engine on

- the number of event sites of each size (``EventPhase1Result.events``, the N_k of
  P(SDC | k)) and that every row the engine reports is a valid site;
- for random event sites (half uniform, half touching a bit that can matter): C, A,
  CEF and CS volume of the golden path (``golden_event_effect``) and of the fast engine
  (``event_effects``), the engine's Phase 1 row (``run_event_phase1``: present exactly
  when CEF or CS volume is non-zero), and the SDC-C count against four sparse and two
  dense random environments (``event_sdc_counts``: its all-environments and its bitset
  kernel).
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, seed
from hypothesis import strategies as st

from cefsim.accelerators import encode_image
from cefsim.analysis.event_sdc import event_sdc_counts
from cefsim.events import event_effects, event_layout, golden_event_effect, run_event_phase1

from . import naive
from .cases import Case, Tally, cases, environment_set, environments, motion_set, profile, sets_of
from .test_single_bit import dense_environments, motion_words

pytestmark = pytest.mark.usefixtures("a2_event_kernels")  # whole-suite runs: wait for warm's A2 kernels

ACCELERATORS = ("A1", "A2", "A3", "A4")
EXAMPLES = 26
EVENTS = 24
MINIMUM = 500


def possible_bits(name, image, case, motion) -> set[tuple[int, int]]:
    """(address, bit) pairs whose flip can change S'_m (the rest only for A3/A4)."""
    wb, grid = int(image.word_bits), case.grid
    words = motion_words(image, motion)
    if name == "A4":
        return {(v // 64, v % 64) for v in case.swept[motion]}
    if name == "A3":
        return {(e, b) for e in naive.a3_reached(words, grid, 8) for b in range(wb)}
    return {(a, b) for a in range(len(words)) for b in range(wb)}


@pytest.mark.parametrize("name", ACCELERATORS)
def test_events_match_the_naive_oracle(name):
    tally = Tally(f"mcu events {name}", unit="event sites")

    @seed(zlib.crc32(name.encode()))  # distinct examples per accelerator (A3 and A3_scaled too)
    @profile(EXAMPLES)
    @given(
        case=cases(name, max_address_bits=8),
        interleave=st.sampled_from([1, 2, 4]),
        sizes=st.lists(st.integers(1, 8), min_size=1, max_size=3, unique=True).map(sorted),
    )
    def check(case, interleave, sizes):
        tally.examples += 1
        tally.shapes[f"G={case.grid} I={interleave} max size={max(sizes)}"] += 1
        ms = motion_set(case)
        image = encode_image(name, ms)
        wb, grid = int(image.word_bits), case.grid
        layout = event_layout(image, interleave)
        phase1 = run_event_phase1(image, ms, layout, sizes)
        rows = {int(e): (int(c), int(v)) for e, c, v in zip(phase1.event, phase1.cef, phase1.cs_volume)}
        # every event site, naively
        sites, first_row, per_size = {}, 0, {k: 0 for k in sizes}
        for m in range(len(case.swept)):
            n_words = int(image.indptr[m + 1] - image.indptr[m])
            for row, column, k, flips in naive.motion_events(n_words, wb, interleave, sizes):
                sites[naive.event_id(first_row, row, column, k, wb, interleave)] = (m, flips)
                per_size[k] += 1
            first_row += -(-n_words // interleave)
        where0 = f"G={grid} seed={case.seed} I={interleave} sizes={sizes}"
        tally.check(where0, "event sites per size", [per_size[k] for k in sizes], [int(n) for n in phase1.events])
        tally.check(where0, "engine rows are event sites", set(), set(rows) - set(sites))
        # a sample of event sites
        rng = np.random.default_rng(case.seed)
        ids = np.array(sorted(sites), dtype=np.int64)
        possible = [possible_bits(name, image, case, m) for m in range(len(case.swept))]
        touching = [e for e, (m, flips) in sites.items() if any(f in possible[m] for f in flips)]
        n = EVENTS // 2
        chosen = np.unique(np.concatenate([
            rng.choice(ids, min(n, ids.size), replace=False),
            rng.choice(np.array(touching, dtype=np.int64), min(n, len(touching)), replace=False),
        ]))  # fmt: skip
        fast = event_effects(image, ms, layout, chosen)
        # sparse and dense environments: the all-environments and the bitset kernel
        env_sets = (environments(case, rng, 4), dense_environments(case, rng, 2))
        sdc = [event_sdc_counts(image, ms, layout, chosen, environment_set(envs)) for envs in env_sets]
        tally.check(where0, "event_effects ids", chosen.tolist(), fast.site.tolist())
        for counts in sdc:
            tally.check(where0, "event_sdc_counts ids", chosen.tolist(), counts.event.tolist())
        for i, e in enumerate(chosen.tolist()):
            m, flips = sites[e]
            where = (where0, e, flips)
            swept = set(case.swept[m])
            oracle = naive.fault_effect(name, motion_words(image, m), swept, grid, flips, 8)
            tally.checked += 1
            tally.with_effect += bool(oracle.critical or oracle.added)
            want = (oracle.critical, oracle.added, oracle.cef, oracle.cs_volume)
            golden = golden_event_effect(image, ms, layout, e)
            got = (frozenset(golden.critical.tolist()), frozenset(golden.added.tolist()), int(golden.cef), int(golden.cs_volume))
            tally.check(where, "golden (C, A, CEF, CS)", want, got)
            tally.check(where, "fast (C, A, CEF, CS)", want, (*sets_of(fast, i), int(fast.cef[i]), int(fast.cs_volume[i])))
            expected_row = (oracle.cef, oracle.cs_volume) if oracle.cef or oracle.cs_volume else None
            tally.check(where, "run_event_phase1 row", expected_row, rows.get(e))
            for envs, counts in zip(env_sets, sdc):
                tally.sdc_checked += len(envs)
                tally.check(where, "SDC-C count", naive.sdc_count(swept, set(oracle.faulty), envs), int(counts.sdc[i]))

    check()
    print(tally.verdict(MINIMUM))


def test_events_of_an_a3_image_at_a_wider_address():
    """A3 at a = 9, S = {(0,0,0)}, I = 1, size 1 (events are single bits): the naive oracle
    gives the 19 lost bits of tests/oracles/test_anchors.py::test_a3_one_voxel, CEF 6 each.
    This test found the event engine taking the A3 model of the default width instead of
    the image's own, so an mcu campaign of A3 at address_bits ≠ 8 was refused mid-run."""
    ms = motion_set(Case(8, (frozenset({0}),), 9, 0))
    image = encode_image("A3", ms, address_bits=9)
    layout = event_layout(image, 1)
    words = motion_words(image, 0)
    want = {}
    for row, column, k, flips in naive.motion_events(len(words), 25, 1, [1]):
        e = naive.fault_effect("A3", words, {0}, 8, flips, 9)
        if e.cef or e.cs_volume:
            want[naive.event_id(0, row, column, k, 25, 1)] = (e.cef, e.cs_volume)
    assert len(want) == 19 and set(want.values()) == {(6, 1)}
    phase1 = run_event_phase1(image, ms, layout, [1])
    assert {int(e): (int(c), int(v)) for e, c, v in zip(phase1.event, phase1.cef, phase1.cs_volume)} == want
    first = min(want)
    g = golden_event_effect(image, ms, layout, first)
    assert (int(g.cef), int(g.cs_volume)) == want[first]
