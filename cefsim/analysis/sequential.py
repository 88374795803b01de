"""Phase 2 in rounds until the reported interval meets the error margin (SPEC §6).

Both sampled modes run as a loop the caller drives or hands to :func:`run_rounds` /
:func:`run_uniform_rounds`:

* **cef-aware**: round 0 (the pilot) draws ``M_h`` bits per CEF group exactly as the
  single-shot plan always did; every later round allocates more bits across the groups
  by Neyman allocation (``m_h ∝ W_h σ_h``, ``W_h = N_h/N``, ``σ_h`` the per-bit spread the
  group's interval implies) toward the total that makes the stratified interval meet the
  margin, at most ``growth`` times the bits sampled so far per round.
* **uniform**: round 0 draws today's Leveugle number of (bit, environment) pairs; later
  rounds grow the pair count toward Leveugle's size at the current estimate (relative
  margin: ``e · p̂``), again at most ``growth`` times per round.

A round is decided from small per-group summaries only (:class:`CefGroups`,
:class:`GroupTally`); the bits it chooses are **positions** in ``[0, N_h)`` — the
``h``-th group's members in site order (for the CEF-0 group: its members with a Phase-1
row, the only ones that can fault) — distinct across rounds and drawn from the seed
with the stream ``stream_rng(seed, "phase2", mode, label, "cef=<v>")`` in round 0 and
``..., "cef=<v>", "round=<r>"`` after it, so a group's draw depends on nothing but its
own history, and the same spec gives the same rounds at any shard count (shards only
measure). Nothing of size ``N_h`` is ever built.

The interval follows the margin: ``absolute`` keeps the bits-as-units Wilson/MOVER
interval of :mod:`cefsim.analysis.stats` (``INTERVAL_METHOD``), ``relative`` uses the
design-effect interval (``DESIGN_INTERVAL_METHOD``), which needs ``Σ sdc_i²`` per group:
the bits-as-units interval cannot reach a relative margin on a rare SDC-C at any sample
size short of the whole group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from ..errors import require
from .sampling import group_sample_sizes, leveugle_n, positions_excluding, sample_without_replacement, stream_rng
from .stats import (
    DESIGN_INTERVAL_METHOD,
    INTERVAL_METHOD,
    clopper_pearson,
    design_effective_size,
    effective_size,
    interval_margin,
    mover_interval,
    require_margin,
    stratified_lower_bound,
    wilson_interval,
)

# Bits (or pairs) of a later round at most this many times those sampled so far.
DEFAULT_GROWTH = 4.0
# ... and at least this fraction more (rounds always make progress).
MIN_STEP = 0.1
# Rounds aim at this fraction of the margin's target: estimates move between rounds.
AIM = 0.9
DEFAULT_MAX_ROUNDS = 10
MAX_ROUNDS_LIMIT = 100


@dataclass(frozen=True)
class RoundConfig:
    """How rounds are drawn and when they stop.

    Attributes
    ----------
    seed : int or numpy.random.SeedSequence
        The density's sampling seed (with ``label`` it names the streams).
    label : str
        Density label, part of the stream names.
    mode : str
        ``"cef-aware"`` or ``"uniform"`` (part of the stream names).
    confidence, error_margin : float
    margin : {"relative", "absolute"}
    M, expected_p, m_policy
        Round-0 sizing as :func:`~cefsim.analysis.sampling.group_sample_sizes`;
        ``m_policy="highest-cef"`` then makes one more round sized by :func:`paper_m`.
    max_rounds : int
        Rounds at most, round 0 included (1 = the single-shot plan).
    max_fi_runs : int, optional
        Phase-2 FI runs at most; every round (the pilot too) is trimmed to stay within it.
    growth : float
        A later round adds at most ``growth`` × the bits (pairs) sampled so far.
    """

    seed: int | np.random.SeedSequence
    label: str = ""
    mode: str = "cef-aware"
    confidence: float = 0.95
    error_margin: float = 0.025
    margin: str = "relative"
    M: int | None = None
    expected_p: float | None = None
    m_policy: str = "per-group"
    max_rounds: int = DEFAULT_MAX_ROUNDS
    max_fi_runs: int | None = None
    growth: float = DEFAULT_GROWTH

    def __post_init__(self):
        require_margin(self.margin)
        require(1 <= int(self.max_rounds) <= MAX_ROUNDS_LIMIT, "max_rounds", f"{self.max_rounds!r} rounds",
                f"1 to {MAX_ROUNDS_LIMIT}")
        require(self.max_fi_runs is None or int(self.max_fi_runs) >= 1, "max_fi_runs",
                f"{self.max_fi_runs!r} is not a positive integer", ">= 1 or null")
        require(float(self.growth) > 1.0, "growth", f"{self.growth!r} does not grow", "> 1")


# --- cef-aware -----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CefGroups:
    """The strata of a cef-aware campaign (merged over shards).

    Attributes
    ----------
    cef : int64 (H,)  CEF value of each group, ascending
    population : int64 (H,)  bits that may be sampled, ``N_h`` (positions ``[0, N_h)``);
        for the CEF-0 group only its bits with a Phase-1 row (the rest cannot fault)
    fault_sites : int  all bits of the campaign; group weights are ``N_h / fault_sites``
    n_environments : int  environments each sampled bit is measured against
    """

    cef: np.ndarray
    population: np.ndarray
    fault_sites: int
    n_environments: int

    def __post_init__(self):
        object.__setattr__(self, "cef", np.asarray(self.cef, dtype=np.int64))
        object.__setattr__(self, "population", np.asarray(self.population, dtype=np.int64))
        require(self.cef.shape == self.population.shape, "groups", "cef and population differ in shape", "(H,) each")
        require(int(self.population.sum()) <= int(self.fault_sites), "groups", "more group bits than fault sites",
                f"<= {self.fault_sites}")
        require(int(self.n_environments) >= 1, "environments.count", f"{self.n_environments}", ">= 1")

    @property
    def weights(self) -> np.ndarray:
        return self.population / float(self.fault_sites)


@dataclass(frozen=True, eq=False)
class GroupTally:
    """Mergeable measurements per CEF group (int64 arrays of shape (H,)).

    ``sampled`` bits, ``n_eval`` (bit, environment) evaluations, ``sdc`` of them giving
    SDC-C, ``sdc_sq`` the sum over the sampled bits of (SDC-C count of the bit)².
    Shards add with ``+``.
    """

    sampled: np.ndarray
    n_eval: np.ndarray
    sdc: np.ndarray
    sdc_sq: np.ndarray

    @classmethod
    def zeros(cls, H: int) -> "GroupTally":
        z = np.zeros(H, dtype=np.int64)
        return cls(z, z.copy(), z.copy(), z.copy())

    @classmethod
    def of_bits(cls, group: np.ndarray, sdc: np.ndarray, n_environments: int, H: int) -> "GroupTally":
        """Tally of bits measured against every environment: ``group`` index and SDC-C
        count of each bit (int arrays of one shape)."""
        group = np.asarray(group, dtype=np.int64)
        sdc = np.asarray(sdc, dtype=np.int64)
        count = np.bincount(group, minlength=H).astype(np.int64)
        return cls(
            sampled=count,
            n_eval=count * int(n_environments),
            sdc=np.bincount(group, weights=sdc, minlength=H).astype(np.int64),
            sdc_sq=np.bincount(group, weights=sdc.astype(np.float64) ** 2, minlength=H).astype(np.int64),
        )

    def __add__(self, other: "GroupTally") -> "GroupTally":
        return GroupTally(*(getattr(self, f) + getattr(other, f) for f in ("sampled", "n_eval", "sdc", "sdc_sq")))


@dataclass(frozen=True, eq=False)
class CefRounds:
    """A cef-aware sequential campaign so far: the rounds measured and their tally."""

    groups: CefGroups
    config: RoundConfig
    sizes: tuple = ()  # one int64 (H,) array of bits drawn per group per measured round
    tally: GroupTally = field(default=None)

    def __post_init__(self):
        if self.tally is None:
            object.__setattr__(self, "tally", GroupTally.zeros(self.groups.cef.size))

    @property
    def rounds(self) -> int:
        return len(self.sizes)

    @property
    def fi_runs(self) -> int:
        """Phase-2 (bit, environment) evaluations so far."""
        return int(self.tally.n_eval.sum())


def first_round(groups: CefGroups, config: RoundConfig) -> np.ndarray:
    """Round-0 bits per group (int64 (H,)): the single-shot plan's ``M_h``
    (:func:`~cefsim.analysis.sampling.group_sample_sizes` on the populations with the
    spec's ``error_margin`` read as absolute, p = 0.5 unless ``expected_p``)."""
    p = 0.5 if config.expected_p is None else float(config.expected_p)
    return group_sample_sizes(
        groups.cef, groups.population, confidence=config.confidence, error_margin=config.error_margin,
        M=config.M, expected_p=p, m_policy=config.m_policy,
    )


def group_positions(config: RoundConfig, cef_value: int, population: int, sizes: Sequence[int]) -> list[np.ndarray]:
    """Positions (int64, ascending, in ``[0, population)``) of one group in each round.

    Round 0 is ``rng.choice(population, sizes[0], replace=False)`` on the stream
    ``stream_rng(seed, "phase2", mode, label, "cef=<v>")`` — the single-shot plan's
    draw, ``members[positions]`` being its sites; round ``r`` draws ``sizes[r]``
    positions not drawn before on ``..., "cef=<v>", "round=<r>"``.
    """
    out, taken = [], np.zeros(0, dtype=np.int64)
    for r, size in enumerate(int(s) for s in sizes):
        names = ("phase2", config.mode, config.label, f"cef={int(cef_value)}") + ((f"round={r}",) if r else ())
        rng = stream_rng(config.seed, *names)
        if r == 0:
            pos = np.sort(rng.choice(int(population), size=size, replace=False)).astype(np.int64)
        else:
            pos = positions_excluding(rng, int(population), size, taken)
        out.append(pos)
        taken = np.concatenate([taken, pos])
    return out


def round_positions(state: CefRounds, sizes: np.ndarray) -> list[np.ndarray]:
    """Positions per group of the next round (drawing ``sizes`` bits per group), given the
    rounds already in ``state``; one int64 array per group."""
    history = [np.asarray(s, dtype=np.int64) for s in state.sizes] + [np.asarray(sizes, dtype=np.int64)]
    return [
        group_positions(state.config, v, n, [int(s[h]) for s in history])[-1]
        for h, (v, n) in enumerate(zip(state.groups.cef.tolist(), state.groups.population.tolist()))
    ]


def record(state: CefRounds, sizes: np.ndarray, measured: GroupTally) -> CefRounds:
    """The state after measuring a round of ``sizes`` bits per group."""
    sizes = np.asarray(sizes, dtype=np.int64)
    require(np.array_equal(np.asarray(measured.sampled), sizes), "measured", "tally does not match the round",
            "one tally row per drawn bit")
    return replace(state, sizes=state.sizes + (sizes,), tally=state.tally + measured)


def _group_sizes(groups: CefGroups, tally: GroupTally, margin: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-group ``(p̂, n_eff)`` float arrays (H,): the mean per-bit SDC-C fraction and
    the effective number of trials behind it — the bits' finite-population size
    (``absolute``) or the design-effective size (``relative``)."""
    m = tally.sampled
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(tally.n_eval > 0, tally.sdc / np.maximum(tally.n_eval, 1), 0.0)
        env = np.where(m > 0, tally.n_eval / np.maximum(m, 1), 1.0)
        mean_sq = np.where(m > 0, tally.sdc_sq / np.maximum(env, 1.0) ** 2 / np.maximum(m, 1), 0.0)
    if margin == "relative":
        return p, design_effective_size(p, mean_sq, m, groups.population, env)
    return p, effective_size(np.maximum(m, 1), np.maximum(groups.population, 1))


def group_intervals(groups: CefGroups, tally: GroupTally, confidence: float, margin: str):
    """Per-group ``(p̂, low, high)`` float arrays (H,): Wilson on the bits' effective size
    (``absolute``) or on the design-effective size (``relative``); groups with nothing
    sampled (or nothing to sample) get ``0, 0, 0`` when empty and ``0, 0, 1`` otherwise."""
    return _wilson_groups(groups, tally, *_group_sizes(groups, tally, margin), confidence)


def _wilson_groups(groups: CefGroups, tally: GroupTally, p: np.ndarray, n_eff: np.ndarray, confidence: float):
    """:func:`group_intervals` from the groups' ``(p̂, n_eff)`` (:func:`_group_sizes`)."""
    low, high = wilson_interval(p, n_eff, confidence)
    empty = groups.population == 0
    unsampled = (tally.sampled == 0) & ~empty
    low = np.where(empty | unsampled, 0.0, low)
    high = np.where(empty, 0.0, np.where(unsampled, 1.0, high))
    return np.where(empty, 0.0, p), low, high


def cef_interval(state: CefRounds) -> dict:
    """``{estimate, ci_low, ci_high, interval_method}`` of ``P(SDC-C_CDM)`` (Eq. 1).

    ``absolute``: MOVER over the groups' Wilson intervals. ``relative``: the upper end
    by MOVER; the lower end Clopper–Pearson on the design-effective size of the whole
    stratified estimate (Korn & Graubard 1998, :func:`stratified_lower_bound`) — MOVER's
    lower end adds the groups' Wilson lower distances, which at the few SDC-C of a pilot
    sit too close to the estimate (covered 178 of 200 seeds on A1, 93 % over 1,000;
    DECISIONS "The relative interval's lower end")."""
    g, c = state.groups, state.config
    p, n_eff = _group_sizes(g, state.tally, c.margin)
    p, low, high = _wilson_groups(g, state.tally, p, n_eff, c.confidence)
    est, lo, hi = mover_interval(g.weights, p, low, high)
    if c.margin == "relative":
        lo = stratified_lower_bound(g.weights, p, n_eff, c.confidence)
    method = DESIGN_INTERVAL_METHOD if c.margin == "relative" else INTERVAL_METHOD
    return {"estimate": est, "ci_low": lo, "ci_high": hi, "interval_method": method}


def margin_report(state: CefRounds) -> dict:
    """Whether the interval meets the margin and by how much, with the rounds' cost.

    Returns the :func:`~cefsim.analysis.stats.interval_margin` dict plus ``p_sdc``
    (:func:`cef_interval`), ``rounds``, ``bits_sampled``, ``fi_runs`` and ``exhausted``
    (every group fully sampled).
    """
    p_sdc = cef_interval(state)
    out = interval_margin(p_sdc["estimate"], p_sdc["ci_low"], p_sdc["ci_high"], state.config.margin,
                          state.config.error_margin)
    out.update(p_sdc=p_sdc, rounds=state.rounds, bits_sampled=int(state.tally.sampled.sum()),
               fi_runs=state.fi_runs, exhausted=bool(np.all(state.tally.sampled >= state.groups.population)))
    return out


def paper_m(top_bits: int, n_environments: int, p_top: float, confidence: float, error_margin: float) -> int:
    """The paper's single ``M`` (§5.3): Leveugle on the highest-CEF group's
    (bits × environments) population at its measured ``P(SDC)`` ``p_top`` with the
    relative margin ``error_margin · p_top`` — a number of (bit, environment) runs."""
    require(0.0 < p_top < 1.0, "p_top", f"{p_top!r} is outside (0, 1)", "0 < p < 1")
    n = leveugle_n(float(top_bits) * float(n_environments), confidence, error_margin * p_top, p_top)
    return int(math.ceil(n))


def _neyman(weight_sigma: np.ndarray, lo: np.ndarray, hi: np.ndarray, total: float) -> np.ndarray:
    """Real allocation ``clip(λ·wσ, lo, hi)`` summing to ``total`` (bisection on λ)."""
    if total >= hi.sum():
        return hi.astype(np.float64)
    a, b = 0.0, 1.0
    while np.clip(b * weight_sigma, lo, hi).sum() < total:
        b *= 2.0
        if b > 1e300:
            break
    for _ in range(200):
        mid = 0.5 * (a + b)
        if np.clip(mid * weight_sigma, lo, hi).sum() < total:
            a = mid
        else:
            b = mid
    return np.clip(b * weight_sigma, lo, hi)


def next_round(state: CefRounds) -> np.ndarray | None:
    """Bits per group (int64 (H,)) of the next round, or ``None`` when the margin is met,
    a cap is reached or every group is fully sampled.

    ``per-group``: Neyman allocation (``m_h ∝ W_h σ_h``, clipped to ``[m_h, N_h]``) of
    the smallest total whose predicted half-width ``√(Σ W_h² σ_h² (1/m'_h − 1/N_h))``
    is at most ``AIM`` × the margin's target, ``σ_h`` from the group's current
    half-width ``d_h² = σ_h² (1/m_h − 1/N_h)`` (a group with no SDC-C yet: its bound
    shrinks as ``d_h m_h / m'_h``); the total grows by ``MIN_STEP`` to
    ``growth`` × the bits so far. ``highest-cef``: with the relative margin one
    round up to ``min(N_h, ⌈paper_m / E⌉)`` bits per group, then stop; with the absolute
    margin round 0 only (the single-shot plan).
    """
    g, c, t = state.groups, state.config, state.tally
    if state.rounds == 0:
        return _within_budget(state, first_round(g, c))
    report = margin_report(state)
    remaining = g.population - t.sampled
    if report["met"] or state.rounds >= c.max_rounds or not np.any(remaining > 0):
        return None
    E = g.n_environments
    if c.m_policy == "highest-cef" and c.M is None:
        if state.rounds > 1 or c.margin != "relative":
            return None
        top = int(np.argmax(np.where(g.population > 0, g.cef, -1)))
        p_top = t.sdc[top] / max(int(t.n_eval[top]), 1)
        if not 0.0 < p_top < 1.0:
            return None
        bits = math.ceil(paper_m(int(g.population[top]), E, float(p_top), c.confidence, c.error_margin) / E)
        add = np.maximum(np.minimum(g.population, bits) - t.sampled, 0)
        return _within_budget(state, add)
    p, low, high = group_intervals(g, t, c.confidence, c.margin)
    # σ_h² such that the group's current half-width d_h² = σ_h² (1/m_h − 1/N_h)
    d2 = np.maximum(p - low, high - p) ** 2
    m = t.sampled.astype(np.float64)
    N = g.population.astype(np.float64)
    open_ = remaining > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma2 = np.where(open_, d2 / np.maximum(1.0 / np.maximum(m, 1.0) - 1.0 / np.maximum(N, 1.0), 1e-300), 0.0)
    w2s2 = g.weights**2 * sigma2
    target = AIM * (c.error_margin * report["p_sdc"]["estimate"] if c.margin == "relative" else c.error_margin)

    # a group with no SDC-C yet has the bound 1 − α^(1/n) ≈ 3/n: it shrinks as 1/m, not 1/√m
    none_seen = open_ & (t.sdc == 0)
    w2d2 = g.weights**2 * d2

    def half_width2(total: float) -> tuple[float, np.ndarray]:
        alloc = _neyman(np.sqrt(w2s2), m, N, total)
        with np.errstate(divide="ignore", invalid="ignore"):
            grown = np.maximum(alloc, 1.0)
            h2 = np.where(none_seen, w2d2 * (np.maximum(m, 1.0) / grown) ** 2,
                          np.where(open_, w2s2 * (1.0 / grown - 1.0 / np.maximum(N, 1.0)), 0.0))
        return float(h2.sum()), alloc

    current = float(m.sum())
    lo = min(current * (1.0 + MIN_STEP), float(N.sum()))
    hi = max(min(c.growth * max(current, 1.0), float(N.sum())), lo)
    if half_width2(hi)[0] > target**2:
        total = hi
    else:  # smallest total whose predicted half-width meets the target
        a, b = lo, hi
        for _ in range(60):
            mid = 0.5 * (a + b)
            if half_width2(mid)[0] <= target**2:
                b = mid
            else:
                a = mid
        total = b if half_width2(lo)[0] > target**2 else lo
    alloc = half_width2(total)[1]
    add = np.maximum(np.minimum(np.ceil(alloc - 1e-9).astype(np.int64) - t.sampled, remaining), 0)
    if add.sum() == 0:
        gain = np.where(open_, w2s2 / np.maximum(m, 1.0) ** 2, -1.0)
        add[int(np.argmax(gain))] = 1
    return _within_budget(state, add)


def _within_budget(state: CefRounds, add: np.ndarray) -> np.ndarray | None:
    """``add`` trimmed (proportionally, down) to the FI-run cap; ``None`` if nothing fits."""
    add = np.asarray(add, dtype=np.int64)
    cap = state.config.max_fi_runs
    if cap is not None:
        left = (int(cap) - state.fi_runs) // state.groups.n_environments
        if add.sum() > left:
            add = np.floor(add * (max(left, 0) / add.sum())).astype(np.int64)
    return add if add.sum() > 0 else None


def run_rounds(groups: CefGroups, measure: Callable[[list[np.ndarray]], GroupTally], config: RoundConfig) -> CefRounds:
    """Run cef-aware rounds to the end.

    ``measure(positions_by_group)`` gets one int64 array of positions per group (the
    round's bits, see :func:`group_positions`) and returns their :class:`GroupTally`
    (in process, or by shards whose tallies are added). Returns the final state; its
    :func:`margin_report` says whether the margin was met.
    """
    state = CefRounds(groups, config)
    sizes = next_round(state)
    while sizes is not None:
        measured = measure(round_positions(state, sizes))
        state = record(state, sizes, measured)
        sizes = next_round(state)
    return state


# --- uniform -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class UniformRounds:
    """A uniform sequential campaign: (bit, environment) pair ids ``site·E + env`` in
    ``[0, fault_sites·E)``, drawn per round; ``n_eval`` pairs measured, ``sdc`` faulting."""

    fault_sites: int
    n_environments: int
    config: RoundConfig
    sizes: tuple = ()
    n_eval: int = 0
    sdc: int = 0

    @property
    def population(self) -> int:
        return int(self.fault_sites) * int(self.n_environments)

    @property
    def rounds(self) -> int:
        return len(self.sizes)


def first_uniform_round(fault_sites: int, n_environments: int, config: RoundConfig) -> int:
    """Round-0 pairs: ``min(P, ⌈Leveugle(P)⌉)``, ``P = fault_sites·E`` (the single-shot plan)."""
    population = int(fault_sites) * int(n_environments)
    p = 0.5 if config.expected_p is None else float(config.expected_p)
    return min(population, math.ceil(leveugle_n(population, config.confidence, config.error_margin, p)))


def uniform_pairs(state: UniformRounds, size: int, taken: np.ndarray | None = None) -> np.ndarray:
    """Pair ids (int64, ascending) of the next round of ``size`` pairs. Round 0 is the
    single-shot plan's ``sample_without_replacement(stream_rng(seed, "phase2", "uniform",
    label), P, n)``; round ``r`` draws new pairs on ``..., label, "round=<r>"``.

    ``taken``: the pairs of the earlier rounds, when the caller kept them (otherwise they
    are drawn again from the seed, which gives the same ones).
    """
    c = state.config
    if taken is not None and state.rounds:
        r = state.rounds
        rng = stream_rng(c.seed, "phase2", "uniform", c.label, f"round={r}")
        return positions_excluding(rng, state.population, int(size), taken)
    taken = np.zeros(0, dtype=np.int64)
    for r, n in enumerate(list(state.sizes) + [int(size)]):
        names = ("phase2", "uniform", c.label) + ((f"round={r}",) if r else ())
        rng = stream_rng(c.seed, *names)
        ids = sample_without_replacement(rng, state.population, n) if r == 0 else positions_excluding(
            rng, state.population, n, taken)
        taken = np.concatenate([taken, ids])
    return ids


def uniform_interval(state: UniformRounds) -> dict:
    """Clopper–Pearson ``{estimate, ci_low, ci_high}`` on the pairs so far, on the
    finite-population effective size ``n(P−1)/(P−n)`` (pairs are drawn without
    replacement from ``P``; the SDC-C count scaled alike); exact (zero width) once every
    pair was measured."""
    n, k = max(int(state.n_eval), 1), int(state.sdc)
    if int(state.n_eval) >= state.population:
        return {"estimate": k / n, "ci_low": k / n, "ci_high": k / n,
                "interval_method": "every (bit, environment) pair measured: exact"}
    n_eff = float(effective_size(np.array([n]), np.array([state.population]))[0])
    lo, hi = clopper_pearson(np.array([k * n_eff / n]), np.array([n_eff]), state.config.confidence)
    return {"estimate": k / n, "ci_low": float(lo[0]), "ci_high": float(hi[0]),
            "interval_method": UNIFORM_INTERVAL_METHOD}


UNIFORM_INTERVAL_METHOD = (
    "Clopper-Pearson on the (bit, environment) pairs, at the finite-population effective size "
    "n(P-1)/(P-n) of the P pairs (SDC-C count scaled alike); per group: Clopper-Pearson on the group's pairs"
)


def uniform_margin_report(state: UniformRounds) -> dict:
    """As :func:`margin_report`, for uniform rounds (``pairs`` = ``fi_runs``)."""
    p_sdc = uniform_interval(state)
    out = interval_margin(p_sdc["estimate"], p_sdc["ci_low"], p_sdc["ci_high"], state.config.margin,
                          state.config.error_margin)
    out.update(p_sdc=p_sdc, rounds=state.rounds, fi_runs=int(state.n_eval),
               exhausted=int(state.n_eval) >= state.population)
    return out


def next_uniform_round(state: UniformRounds) -> int | None:
    """Pairs of the next round, or ``None`` (margin met, cap, population exhausted).

    The total grows toward ``⌈Leveugle(P, e', p̃)⌉`` with ``p̃`` the estimate (the upper
    end when no SDC-C was seen) and ``e' = e·p̃`` (relative) or ``e``; at most ``growth``
    × the pairs so far, at least one more.
    """
    c = state.config
    if state.rounds == 0:
        first = first_uniform_round(state.fault_sites, state.n_environments, c)
        return min(first, int(c.max_fi_runs)) if c.max_fi_runs is not None else first
    report = uniform_margin_report(state)
    current = int(state.n_eval)
    if report["met"] or state.rounds >= c.max_rounds or current >= state.population:
        return None
    est = report["p_sdc"]
    p = est["estimate"] if state.sdc > 0 else est["ci_high"]
    p = min(max(p, 1e-12), 0.5)
    e = AIM * (c.error_margin * p if c.margin == "relative" else c.error_margin)
    need = leveugle_n(state.population, c.confidence, min(e, 0.999), p)
    step = max(math.ceil(current * (1.0 + MIN_STEP)), current + 1)
    total = min(max(math.ceil(need), step), max(int(c.growth * current), step), state.population)
    add = total - current
    if c.max_fi_runs is not None:
        add = min(add, int(c.max_fi_runs) - current)
    return add if add > 0 else None


def run_uniform_rounds(
    fault_sites: int, n_environments: int, measure: Callable[[np.ndarray], tuple[int, int]], config: RoundConfig
) -> UniformRounds:
    """Run uniform rounds to the end; ``measure(pair_ids)`` returns ``(n_eval, sdc)``."""
    state = UniformRounds(int(fault_sites), int(n_environments), replace(config, mode="uniform"))
    size = next_uniform_round(state)
    drawn = []
    while size is not None:
        ids = uniform_pairs(state, size, np.concatenate(drawn) if drawn else None)
        drawn.append(ids)
        n_eval, sdc = measure(ids)
        require(int(n_eval) == size, "measured", "pair count does not match the round", f"{size}")
        state = replace(state, sizes=state.sizes + (int(size),), n_eval=state.n_eval + int(n_eval),
                        sdc=state.sdc + int(sdc))
        size = next_uniform_round(state)
    return state


# --- FI-run accounting (SPEC §6) -----------------------------------------------------


def fi_run_counts(mode: str, fault_sites: int, n_environments: int, phase2_evaluations: int) -> dict:
    """``fi_runs`` (Phase 2), ``fi_runs_phase1``, exhaustive runs and both speedups.

    ``fi_runs``: Phase-2 (bit, environment) evaluations (exhaustive: every bit against
    every environment). ``fi_runs_phase1``: one per fault site for cef-aware, 0 for
    uniform and exhaustive (exhaustive FI as the paper counts it needs no Phase 1).
    ``speedup`` = exhaustive / (Phase 1 + Phase 2); ``speedup_phase2`` = exhaustive /
    Phase 2 (``None`` for zero runs).
    """
    exhaustive = int(fault_sites) * int(n_environments)
    phase2 = exhaustive if mode == "exhaustive" else int(phase2_evaluations)
    phase1 = int(fault_sites) if mode == "cef-aware" else 0
    total = phase1 + phase2
    return {
        "fi_runs": phase2,
        "fi_runs_phase1": phase1,
        "fi_runs_exhaustive": exhaustive,
        "speedup": exhaustive / total if total else None,
        "speedup_phase2": exhaustive / phase2 if phase2 else None,
    }


def measured_error(estimate: float, exact: float) -> dict:
    """``{p_sdc, abs_error, rel_error}`` of an estimate against the exhaustive value
    (``rel_error`` ``None`` when the exact value is 0)."""
    err = abs(float(estimate) - float(exact))
    return {"p_sdc": float(exact), "abs_error": err, "rel_error": err / float(exact) if exact > 0 else None}
