"""Sample sizes (Leveugle et al. 2009) and deterministic samplers for Phase 2 (SPEC §6).

All randomness comes from :func:`stream_rng`, a ``numpy.random.Generator`` built from the
campaign seed plus a fixed stream label (and the density label), never from global state.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from ..errors import require

M_POLICIES = ("per-group", "highest-cef")


def stream_rng(seed: int | np.random.SeedSequence, *labels: str) -> np.random.Generator:
    """A generator for one named random stream.

    The stream is ``SeedSequence(entropy, spawn_key=key + bytes of "label1/label2/...")``
    where ``entropy``/``key`` come from ``seed`` (an int, or a ``SeedSequence`` such as
    the campaign's per-density sequence), so the same seed and labels always give the
    same numbers on every machine and process.
    """
    base = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    key = tuple(base.spawn_key) + tuple("/".join(labels).encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence(base.entropy, spawn_key=key))


def normal_quantile(confidence: float) -> float:
    """Two-sided normal quantile ``t = Φ⁻¹(1 − (1 − c)/2)`` (1.95996… for c = 0.95)."""
    require(0.0 < confidence < 1.0, "confidence", f"{confidence!r} is outside (0, 1)", "0 < c < 1")
    return float(stats.norm.ppf(1.0 - (1.0 - confidence) / 2.0))


def leveugle_n(N: float, confidence: float, error_margin: float, p: float = 0.5) -> float:
    """Leveugle et al. (2009) statistical fault-injection sample size.

    ``n = N / (1 + e²(N − 1) / (t² p (1 − p)))``, ``t`` the two-sided normal quantile of
    ``confidence``, ``e`` the (absolute) error margin, ``p`` the expected proportion.

    Parameters
    ----------
    N : float
        Population size (fault sites, or fault sites × environments).
    confidence : float
        Confidence level in (0, 1), e.g. 0.95.
    error_margin : float
        Error margin in (0, 1), e.g. 0.025.
    p : float
        Expected proportion in (0, 1); 0.5 (the worst case) unless a pilot estimate exists.

    Returns
    -------
    float
        The (fractional) sample size; 0 for an empty population.
    """
    require(0.0 < error_margin < 1.0, "error_margin", f"{error_margin!r} is outside (0, 1)", "0 < e < 1")
    require(0.0 < p < 1.0, "expected_p", f"{p!r} is outside (0, 1)", "0 < p < 1")
    if N <= 0:
        return 0.0
    t = normal_quantile(confidence)
    return float(N / (1.0 + error_margin**2 * (N - 1.0) / (t**2 * p * (1.0 - p))))


def group_sample_sizes(
    group_cef: np.ndarray,
    group_bits: np.ndarray,
    *,
    confidence: float,
    error_margin: float,
    M: int | None = None,
    expected_p: float = 0.5,
    m_policy: str = "per-group",
) -> np.ndarray:
    """Bits to sample per CEF group, ``M_h`` (int64, shape ``(H,)``).

    ``per-group`` (default): ``M_h = min(N_h, ceil(n(N_h)))`` with ``n`` from
    :func:`leveugle_n`. ``highest-cef`` (the paper's variant): one ``M = ceil(n(N_h*))``
    from the group ``h*`` with the highest CEF, ``M_h = min(N_h, M)``. A given ``M``
    overrides both: ``M_h = min(N_h, M)``.
    """
    group_bits = np.asarray(group_bits, dtype=np.int64)
    require(m_policy in M_POLICIES, "m_policy", f"{m_policy!r} is unknown", " | ".join(M_POLICIES))
    if M is not None:
        require(int(M) >= 1, "M", f"{M!r} is not a positive integer", ">= 1")
        return np.minimum(group_bits, int(M))
    if group_bits.size == 0:
        return group_bits.copy()
    if m_policy == "highest-cef":
        top = int(np.argmax(group_cef))
        m = math.ceil(leveugle_n(float(group_bits[top]), confidence, error_margin, expected_p))
        return np.minimum(group_bits, m)
    n = [math.ceil(leveugle_n(float(b), confidence, error_margin, expected_p)) for b in group_bits]
    return np.minimum(group_bits, np.asarray(n, dtype=np.int64))


def sample_without_replacement(rng: np.random.Generator, population: int, size: int) -> np.ndarray:
    """``size`` distinct ids drawn uniformly from ``[0, population)`` (int64, ascending).

    A large range (e.g. the ~10¹³ (bit, environment) pairs of a uniform campaign) is never
    materialized: ids are drawn in batches and repeats rejected, deterministically for a
    given ``rng``. A range at most four times the sample is enumerated and sampled.
    """
    require(0 <= size <= population, "M", f"cannot draw {size} of {population}", f"0..{population}")
    if size == population:
        return np.arange(population, dtype=np.int64)
    if population <= 4 * size:
        return np.sort(rng.choice(population, size=size, replace=False)).astype(np.int64)
    chosen = np.zeros(0, dtype=np.int64)
    while chosen.size < size:
        need = size - chosen.size
        draw = _first_occurrences(rng.integers(0, population, size=need + 16, dtype=np.int64))
        draw = draw[~_contains(np.sort(chosen), draw)]
        chosen = np.concatenate([chosen, draw[:need]])
    return np.sort(chosen)


def positions_excluding(
    rng: np.random.Generator, population: int, size: int, taken: np.ndarray
) -> np.ndarray:
    """``size`` distinct positions of ``[0, population)`` not in ``taken`` (int64, ascending).

    Deterministic for a given ``rng`` and ``taken``; never materializes the population
    unless it is at most four times the positions involved (``taken`` plus the draw), when
    the free positions are enumerated and sampled.

    Parameters
    ----------
    population : int
        Size of the range (bits of a CEF group, up to ~10⁹; or (bit, environment) pairs).
    size : int
        Positions to draw, ``0 ≤ size ≤ population − |taken|``.
    taken : int64 array
        Positions drawn before (distinct, any order).
    """
    taken = _sorted_unique(np.asarray(taken, dtype=np.int64))
    require(taken.size == 0 or (taken[0] >= 0 and taken[-1] < population), "positions",
            "earlier positions lie outside the population", f"0..{population - 1}")
    free = population - taken.size
    require(0 <= size <= free, "positions", f"cannot draw {size} of {free} free positions", f"0..{free}")
    if size == 0:
        return np.zeros(0, dtype=np.int64)
    if population <= 4 * (taken.size + size):
        free_mask = np.ones(population, dtype=bool)
        free_mask[taken] = False
        rest = np.flatnonzero(free_mask).astype(np.int64)
        return np.sort(rng.choice(rest, size=size, replace=False)).astype(np.int64)
    chosen = np.zeros(0, dtype=np.int64)
    while chosen.size < size:
        need = size - chosen.size
        draw = _first_occurrences(rng.integers(0, population, size=need + 16, dtype=np.int64))
        draw = draw[~_contains(np.sort(chosen), draw) & ~_contains(taken, draw)]
        chosen = np.concatenate([chosen, draw[:need]])
    return np.sort(chosen)


def _first_occurrences(draw: np.ndarray) -> np.ndarray:
    """``draw`` without repeats, each value at its first occurrence, in draw order."""
    order = np.argsort(draw, kind="stable")
    first = np.ones(draw.size, dtype=bool)
    first[order[1:]] = draw[order[1:]] != draw[order[:-1]]
    return draw[first]


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    a = np.sort(a)
    return a[np.concatenate([[True], a[1:] != a[:-1]])] if a.size else a


def _contains(sorted_values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Membership of ``x`` in an ascending array (bool, shape of ``x``)."""
    if sorted_values.size == 0:
        return np.zeros(x.shape, dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_values, x), sorted_values.size - 1)
    return sorted_values[pos] == x
