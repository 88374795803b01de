"""Single-bit faults (SPEC §4–§6) against the naive oracles of :mod:`tests.oracles.naive`.

Per accelerator, hypothesis draws small random motion sets (G = 8 or 16, one to three
motions, unions of boxes plus stray voxels; A3 at the address width they need, up to
10 bits) and random fault sites in them — half uniform over every stored bit, half
among the bits that can matter (A3: entries the fault-free traversal reads; A4: the
bits of swept voxels; A1 and A2: every bit). For each site the naive oracle flips the
bit, decodes the words the slow way, diffs the swept space and counts the CEF; it must
equal

- the golden path (``cefsim.phase1.golden_fault_effect``, paper Algorithm 1),
- the fast engine (``fault_effects``: C_b, A_b, CEF, CS volume; ``run_phase1``: the
  site's row, or no row exactly when both are zero),

and, against four sparse and two dense random environments per example, the naive
SDC-C verdict must equal the golden CDM's (``collision_vector`` of the fault-free and the
faulty words) and the counts of Phase 2 (``run_phase2_shard``) in three modes, which
between them take every Phase 2 kernel (:func:`phase2_counts`). Every example also checks the
encoder against SPEC §4: the naive decoding of the fault-free words is S_m, A1/A3/A4
words are bit for bit what the spec prescribes, A2 boxes lie in S_m and cannot grow.
"""

from __future__ import annotations

import zlib
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, seed

from cefsim.accelerators import accelerator_of, encode_image
from cefsim.analysis import plan_phase2, run_phase2_shard
from cefsim.phase1 import fault_effects, golden_fault_effect, run_phase1

from . import naive
from .cases import Tally, cases, environment_set, environments, motion_set, profile, sets_of

ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")
EXAMPLES = 26  # hypothesis examples per accelerator
BITS = 24  # fault sites per example (half uniform, half where an effect is possible)
MINIMUM = 500  # fault sites per accelerator per run
ENVIRONMENTS = 4


def locate(image, site: int) -> tuple[int, int, int]:
    """Global site id → (motion, address, bit), from the image's plain indptr (ARCHITECTURE
    'Fault sites')."""
    word, b = divmod(int(site), int(image.word_bits))
    indptr = [int(x) for x in image.indptr]
    motion = max(m for m in range(len(indptr) - 1) if indptr[m] <= word)
    return motion, word - indptr[motion], b


def motion_words(image, motion: int) -> list[int]:
    return [int(w) for w in image.words[int(image.indptr[motion]) : int(image.indptr[motion + 1])]]


def check_encoding(name, image, case, tally) -> None:
    grid, a = case.grid, case.address_bits
    for m, swept in enumerate(case.swept):
        words = motion_words(image, m)
        tally.check((m,), "decode(encode(S_m))", set(swept), naive.decode(name, words, grid, a))
        if name == "A1":
            tally.check((m,), "A1 words", naive.encode_a1(set(swept), grid), words)
        elif name == "A4":
            tally.check((m,), "A4 words", naive.encode_a4(set(swept), grid), words)
        elif name in ("A3", "A3_scaled"):
            tally.check((m,), "A3 words", naive.encode_a3(set(swept), grid, a)[0], words)
        else:
            k = naive.log2(grid)
            for address, w in enumerate(words):
                box = naive.decode_a2([w], grid)
                tally.check((m, address), "A2 box inside S_m", True, bool(box) and box <= swept)
                lo = [naive.field(w, i * k, k) for i in range(3)]
                hi = [naive.field(w, (i + 3) * k, k) for i in range(3)]
                for axis in range(3):
                    for grow_hi in (False, True):
                        c = hi[axis] + 1 if grow_hi else lo[axis] - 1
                        if not 0 <= c < grid:
                            continue
                        l2, h2 = list(lo), list(hi)
                        l2[axis] = h2[axis] = c
                        layer = naive.decode_a2([sum(v << (i * k) for i, v in enumerate(l2 + h2))], grid)
                        tally.check((m, address, axis, grow_hi), "A2 box maximal", False, layer <= swept)


def chosen_sites(name, image, case, rng) -> np.ndarray:
    wb, grid = int(image.word_bits), case.grid
    possible = []
    for m, swept in enumerate(case.swept):
        base = int(image.indptr[m]) * wb
        if name == "A4":
            possible += [base + v for v in swept]  # bit v % 64 of word v // 64
        elif name in ("A3", "A3_scaled"):
            reached = naive.a3_reached(motion_words(image, m), grid, case.address_bits)
            possible += [base + e * wb + b for e in reached for b in range(wb)]
        else:
            possible += list(range(base, int(image.indptr[m + 1]) * wb))
    n = BITS // 2
    uniform = rng.choice(image.fault_sites, min(n, image.fault_sites), replace=False)
    targeted = rng.choice(np.array(possible, dtype=np.int64), min(n, len(possible)), replace=False)
    return np.unique(np.concatenate([uniform, targeted]).astype(np.int64))


def dense_environments(case, rng, count) -> list[frozenset]:
    """Environments occupying ~15 % of the grid plus a voxel of a swept space."""
    n = case.grid**3
    out = []
    for _ in range(count):
        e = set(int(u) for u in rng.choice(n, int(0.15 * n), replace=False))
        s = sorted(case.swept[int(rng.integers(len(case.swept)))])
        e.add(int(s[int(rng.integers(len(s)))]))
        out.append(frozenset(e))
    return out


def phase2_counts(image, ms, phase1, sites, envs, tally) -> dict:
    """SDC-C count per site from run_phase2_shard in three modes: exhaustive (every
    Phase-1 row), a cef-aware plan listing ``sites``, and uniform pairs (every site with
    every environment). Between them and the two environment densities they take every
    Phase 2 kernel: A1's environment-major one (exhaustive), A3's octree one, and for the
    others the all-environments pass, the environment-bitset one (few sites per motion in
    dense environments) and the pair kernel."""
    E = len(envs)
    env_set = environment_set(envs)
    plan = plan_phase2("exhaustive", phase1, image, E, seed=0, label="oracle")
    listed = replace(plan, mode="cef-aware", sites=sites, pair_env=np.zeros(0, np.int64))
    pairs = replace(plan, mode="uniform", sites=np.repeat(sites, E), pair_env=np.tile(np.arange(E, dtype=np.int64), sites.size))
    out = {}
    for mode, p in (("exhaustive", plan), ("cef-aware", listed), ("uniform", pairs)):
        counts = run_phase2_shard(p, image, ms, env_set, 0, ms.n_motions, phase1)
        if mode != "exhaustive":
            tally.check(mode, "Phase 2 sites", sites.tolist(), counts.site.tolist())
            tally.check(mode, "Phase 2 n_eval", [E] * sites.size, counts.n_eval.tolist())
        out[mode] = {int(s): int(c) for s, c in zip(counts.site, counts.sdc)}
    return out


@pytest.mark.parametrize("name", ACCELERATORS)
def test_single_bit_faults_match_the_naive_oracle(name):
    tally = Tally(f"single-bit {name}")

    @seed(zlib.crc32(name.encode()))  # distinct examples per accelerator (A3 and A3_scaled too)
    @profile(EXAMPLES)
    @given(case=cases(name))
    def check(case):
        tally.examples += 1
        tally.shapes[f"G={case.grid} a={case.address_bits} motions={len(case.swept)}"] += 1
        ms = motion_set(case)
        image = encode_image(name, ms, address_bits=case.address_bits if name.startswith("A3") else None)
        acc, grid, a = accelerator_of(image), case.grid, case.address_bits
        check_encoding(name, image, case, tally)
        rng = np.random.default_rng(case.seed)
        sites = chosen_sites(name, image, case, rng)
        phase1 = run_phase1(image, ms)
        rows = {int(s): (int(c), int(v)) for s, c, v in zip(phase1.site, phase1.cef, phase1.cs_volume)}
        fast = fault_effects(image, ms, sites)
        tally.check(None, "fault_effects sites", sites.tolist(), fast.site.tolist())
        # two environment sets: sparse (a few voxels each) and dense (~15 % of the grid),
        # so that Phase 2 takes each of its kernels (see phase2_counts)
        sparse = environments(case, rng, ENVIRONMENTS)
        dense = dense_environments(case, rng, 2)
        measured = {id(e): phase2_counts(image, ms, phase1, sites, e, tally) for e in (sparse, dense)}
        for i, site in enumerate(sites.tolist()):
            motion, address, b = locate(image, site)
            where = (f"G={case.grid} seed={case.seed} a={a}", motion, address, b)
            words = motion_words(image, motion)
            swept = set(case.swept[motion])
            oracle = naive.fault_effect(name, words, swept, grid, [(address, b)], a)
            tally.checked += 1
            tally.with_effect += bool(oracle.critical or oracle.added)
            golden = golden_fault_effect(image, ms, motion, address, b)
            want = (oracle.critical, oracle.added, oracle.cef, oracle.cs_volume)
            got = (frozenset(golden.critical.tolist()), frozenset(golden.added.tolist()), int(golden.cef), int(golden.cs_volume))
            tally.check(where, "golden (C, A, CEF, CS)", want, got)
            tally.check(where, "fast (C, A, CEF, CS)", want, (*sets_of(fast, i), int(fast.cef[i]), int(fast.cs_volume[i])))
            expected_row = (oracle.cef, oracle.cs_volume) if oracle.cef or oracle.cs_volume else None
            tally.check(where, "run_phase1 row", expected_row, rows.get(site))
            # SDC-C per environment: naive, golden CDM, Phase 2 (each mode's kernel)
            clean = np.array(words, dtype=np.uint64)
            faulty = np.array(naive.flip(words, [(address, b)]), dtype=np.uint64)
            for envs in (sparse, dense):
                verdicts = [naive.sdc(swept, set(oracle.faulty), e) for e in envs]
                golden_verdicts = []
                for e in envs:
                    obstacles = np.array(sorted(e), dtype=np.int64)
                    golden_verdicts.append(
                        bool(acc.collision_vector(clean, grid, obstacles).any())
                        and not bool(acc.collision_vector(faulty, grid, obstacles).any())
                    )
                tally.sdc_checked += len(envs)
                tally.check(where, "golden SDC-C verdicts", verdicts, golden_verdicts)
                for mode, counts in measured[id(envs)].items():
                    tally.check(where, f"Phase 2 {mode} SDC-C count", sum(verdicts), counts.get(site, 0))

    check()
    print(tally.verdict(MINIMUM))
