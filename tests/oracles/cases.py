"""Random small motion sets and environments for the oracle tests (hypothesis), and
the bookkeeping of cases checked and disagreements.

The strategies only build plain data (voxel sets, seeds); the engine objects the tests
compare against are made from it with the engine's own constructors.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from hypothesis import HealthCheck, reject, settings
from hypothesis import strategies as st

from . import naive

# A fixed, derandomized profile: the same examples on every run and machine, no
# example database, no deadline (numba's first call compiles).
settings.register_profile(
    "oracles",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)


def profile(max_examples: int) -> settings:
    """The oracle profile with ``max_examples`` (applied per test, never loaded globally:
    under xdist --dist loadfile other test files share the process)."""
    return settings(settings.get_profile("oracles"), max_examples=max_examples)


@st.composite
def swept_spaces(draw, grid: int) -> frozenset:
    """A non-empty voxel set: a union of 1–3 boxes (sides 1–5) plus up to 4 loose
    voxels — arm-like blobs with corners, overlaps and stray voxels."""
    out = set()
    for _ in range(draw(st.integers(1, 3))):
        side = [draw(st.integers(1, min(5, grid))) for _ in range(3)]
        lo = [draw(st.integers(0, grid - s)) for s in side]
        for z in range(lo[2], lo[2] + side[2]):
            for y in range(lo[1], lo[1] + side[1]):
                for x in range(lo[0], lo[0] + side[0]):
                    out.add(naive.index(x, y, z, grid))
    for _ in range(draw(st.integers(0, 4))):
        out.add(draw(st.integers(0, grid**3 - 1)))
    return frozenset(out)


@dataclass(frozen=True)
class Case:
    grid: int
    swept: tuple  # one frozenset per motion
    address_bits: int  # A3 / A3_scaled width (8 for the others)
    seed: int  # for the bits and environments drawn with numpy


@st.composite
def cases(draw, name: str, grids=(8, 16), max_address_bits: int = 10) -> Case:
    grid = draw(st.sampled_from(grids))
    swept = tuple(draw(swept_spaces(grid)) for _ in range(draw(st.integers(1, 3))))
    a = 8
    if name in ("A3", "A3_scaled"):
        nodes = max(naive.encode_a3(set(s), grid, None)[1] for s in swept)
        need = max(8, (nodes - 1).bit_length())
        if need > max_address_bits:
            reject()
        a = draw(st.integers(need, max_address_bits)) if need < max_address_bits else need
    return Case(grid, swept, a, draw(st.integers(0, 2**32 - 1)))


def motion_set(case: Case) -> SimpleNamespace:
    """A MotionSet-like object (the fields encode_image and the engines read)."""
    voxels = [np.array(sorted(s), dtype=np.int32) for s in case.swept]
    return SimpleNamespace(
        grid=case.grid,
        reach_m=0.9,
        n_motions=len(voxels),
        swept_indptr=np.concatenate([[0], np.cumsum([v.size for v in voxels])]).astype(np.int64),
        swept_voxels=np.concatenate(voxels),
    )


def environments(case: Case, rng: np.random.Generator, count: int = 4) -> list[frozenset]:
    """``count`` obstacle sets: a few voxels of some motion's swept space (so that
    SDC-C can happen) and a few anywhere; one of them far from everything at times."""
    grid = case.grid
    out = []
    for _ in range(count):
        e = set()
        s = sorted(case.swept[int(rng.integers(len(case.swept)))])
        for _ in range(int(rng.integers(0, 3))):
            e.add(int(s[int(rng.integers(len(s)))]))
        for _ in range(int(rng.integers(0, 4))):
            e.add(int(rng.integers(grid**3)))
        if not e:
            e.add(int(rng.integers(grid**3)))
        out.append(frozenset(e))
    return out


def environment_set(envs: list[frozenset]) -> SimpleNamespace:
    """An EnvironmentSet-like object (obstacle CSR)."""
    voxels = [np.array(sorted(e), dtype=np.int32) for e in envs]
    return SimpleNamespace(
        n_environments=len(voxels),
        obstacle_indptr=np.concatenate([[0], np.cumsum([v.size for v in voxels])]).astype(np.int64),
        obstacle_voxels=np.concatenate(voxels) if voxels else np.zeros(0, np.int32),
    )


@dataclass
class Tally:
    """Cases checked and disagreements found (each disagreement described)."""

    what: str
    unit: str = "fault sites"
    examples: int = 0
    checked: int = 0
    sdc_checked: int = 0
    with_effect: int = 0
    disagreements: list = field(default_factory=list)
    shapes: Counter = field(default_factory=Counter)  # examples per kind (grid, width, ...)

    def mismatch(self, where, what, oracle, engine) -> None:
        self.disagreements.append((where, what, oracle, engine))

    def check(self, where, what, oracle, engine) -> None:
        if oracle != engine:
            self.mismatch(where, what, oracle, engine)

    def verdict(self, minimum: int) -> str:
        head = (
            f"{self.what}: {self.examples} examples, {self.checked} {self.unit} checked "
            f"({self.with_effect} with C ≠ ∅ or A ≠ ∅), {self.sdc_checked} SDC-C verdicts, "
            f"{len(self.disagreements)} disagreements; examples by kind {dict(sorted(self.shapes.items()))}"
        )
        assert not self.disagreements, head + "".join(f"\n  {d}" for d in self.disagreements[:8])
        assert self.checked >= minimum, head
        return head


def sets_of(effects, i) -> tuple[frozenset, frozenset]:
    return frozenset(effects.critical(i).tolist()), frozenset(effects.added(i).tolist())
