"""The engine's decoders, collision circuits and face rule against the naive oracles, on
arbitrary words (not only images the encoder wrote: faulty words may hold anything).

- ``decode`` (used by the golden path for A_b) and ``collision_vector`` asked about every
  voxel of the grid (used by the golden path for C_b and by the golden SDC-C verdicts)
  must both give the naive decoding of SPEC §4.
- ``cefsim.grid.exposed_faces`` (the golden path's CEF) must count what the naive
  SPEC §5 face rule counts.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given, seed
from hypothesis import strategies as st

from cefsim.accelerators import get_accelerator
from cefsim.grid import exposed_faces

from . import naive
from .cases import Tally, profile

EXAMPLES = 60


@st.composite
def word_sets(draw, name):
    grid = draw(st.sampled_from([8, 16]))
    a = draw(st.integers(8, 10)) if name.startswith("A3") else 8
    wb = naive.word_bits(name, grid, a)
    if name in ("A1", "A2"):
        n = draw(st.integers(1, 12))
    elif name == "A4":
        n = grid**3 // 64
    else:
        n = 1 << a
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if name.startswith("A3"):
        # a few random nodes at low addresses, the rest zero (as an image); pointers
        # random over the whole address space, so they may land anywhere
        words = [0] * n
        for address in range(int(rng.integers(1, 12))):
            words[address] = int(rng.integers(0, 1 << 16)) | int(rng.integers(0, 1 << a)) << 16
    elif name == "A4":
        density = draw(st.sampled_from([0.0, 0.02, 0.2, 0.6]))
        words = [sum(1 << i for i in range(64) if rng.random() < density) for _ in range(n)]
    else:
        words = [int(rng.integers(0, 1 << wb)) for _ in range(n)]
    return grid, a, words


@pytest.mark.parametrize("name", ["A1", "A2", "A3", "A3_scaled", "A4"])
def test_decode_and_collision_vector_match_the_naive_decoder(name):
    tally = Tally(f"decoders {name}", unit="word sets (decode and collision_vector on every voxel)")

    @seed(zlib.crc32(name.encode()))  # distinct examples per accelerator
    @profile(EXAMPLES)
    @given(case=word_sets(name))
    def check(case):
        grid, a, words = case
        tally.examples += 1
        tally.shapes[f"G={grid} a={a}" if name.startswith("A3") else f"G={grid}"] += 1
        acc = get_accelerator(name, a if name.startswith("A3") else None)
        arr = np.array(words, dtype=np.uint64)
        want = naive.decode(name, words, grid, a)
        tally.checked += 1
        tally.with_effect += bool(want)
        tally.check((grid, a), "decode", want, set(acc.decode(arr, grid).tolist()))
        every = np.arange(grid**3, dtype=np.int64)
        hits = set(np.flatnonzero(acc.collision_vector(arr, grid, every)).tolist())
        tally.check((grid, a), "collision_vector", want, hits)

    check()
    print(tally.verdict(EXAMPLES))


@st.composite
def face_cases(draw):
    grid = draw(st.sampled_from([8, 16]))
    n = grid**3
    critical = draw(st.sets(st.integers(0, n - 1), max_size=40))
    extra = draw(st.sets(st.integers(0, n - 1), max_size=80))
    # neighbours of the critical voxels, so that covered faces happen often
    near = set()
    for v in critical:
        x, y, z = naive.coords(v, grid)
        for dx, dy, dz in naive.DIRECTIONS:
            if 0 <= x + dx < grid and 0 <= y + dy < grid and 0 <= z + dz < grid and draw(st.booleans()):
                near.add(naive.index(x + dx, y + dy, z + dz, grid))
    return grid, critical, critical | extra | near if draw(st.booleans()) else extra | near


def test_exposed_faces_matches_the_naive_face_rule():
    tally = Tally("exposed faces", unit="(critical, covered) sets")

    @profile(200)
    @given(case=face_cases())
    def check(case):
        grid, critical, covered = case
        tally.examples += 1
        tally.shapes[f"G={grid}"] += 1
        tally.checked += 1
        mask = np.zeros(grid**3, dtype=bool)
        mask[sorted(covered)] = True
        got = exposed_faces(np.array(sorted(critical), dtype=np.int64), mask, grid)
        tally.check((grid, sorted(critical)[:4]), "faces", naive.exposed_faces(critical, covered, grid), got)

    check()
    print(tally.verdict(200))
