"""Exact cheapest technique assignment under a FIT bound (SPEC §8 SIL plans).

Problem: structures of FIT ``f ≥ 0`` (n,), techniques ``0..S`` with area factors
``area[t]`` (``area[0] = 1``) and residual-FIT factors ``factor[t]`` (``factor[0] = 1``);
minimise the extra area ``Σ (area[t_i] − 1)`` subject to ``Σ f_i·factor[t_i] ≤ B·(1+1e-9)``.

Why thresholds suffice (rearrangement): for given numbers of structures per technique the
FIT left is smallest when the larger ``f`` get the stronger techniques (``factor``
decreasing), so some optimum is *monotone*: with ``s`` the FIT sorted descending and
``k_j`` the number of structures at technique ``≥ j`` (``n ≥ k_1 ≥ … ≥ k_S ≥ 0``), cost
``Σ_j w_j k_j`` (``w_j = area[j] − area[j−1]`` in integer units, e.g. 0.05 for the
latches: 3, 17, 30) and FIT left ``total − Σ_j g_j P(k_j)`` (``g_j = factor[j−1] −
factor[j]``, ``P(k)`` the sum of the ``k`` largest). Equal FIT values are ordered by
structure index (lower first), which fixes the assignment.

Proof of optimality (Lagrangian reduced costs). With ``λ = 1/ρ*`` at the LP break ratio
``ρ*`` (upgrades by gain per area ``f·g_j/w_j``, the former greedy's order) and any
anchors ``K_j``, the identity ``cost = L + λ·(gain − G) + Σ_j D_j(k_j)`` holds with
``L = Σ w_j K_j − λ(Σ g_j P(K_j) − G)``, ``G = total − B(1+1e-9)`` and
``D_j(k) = w_j(k − K_j) − λ g_j (P(k) − P(K_j))``; with ``K_j`` the LP counts each
``D_j ≥ 0`` is convex with minimum 0 at ``K_j`` (the technique steps' gain per area
decreases — the tables are convex — which the code checks). A feasible plan has
``gain ≥ G``, so its cost is ``≥ L + Σ D_j(k_j)``: every plan outside the *core*
``Σ D_j(k_j) ≤ γ`` costs more than ``L + γ``. The core is searched exhaustively — each
step's window ``{k: D_j(k) ≤ γ}`` by binary search, all steps but the widest enumerated
(combinations with ``Σ D ≤ γ``), the widest one's smallest feasible count found per
combination by :func:`kernels.core_plans` — and if its best plan costs ``≤ L + γ`` it is
optimal; otherwise ``γ`` grows ×4 (capped at ``best − L``, where the core then holds
every cheaper plan). ``L`` and ``D`` are computed with a slack for their rounding.

Floating point: ``P`` is a compensated prefix sum (error ``≲ 2u·P``, ``u`` the unit
roundoff, for any n); the search judges a plan *surely* feasible when its FIT left from
``P`` is ``≤ B(1+1e-9) − E`` and *possibly* feasible within ``+E`` (``E`` a bound on that
rounding, ~1e-15 of the total FIT). Possibly-feasible plans cheaper than the best sure one
are settled by summing their FIT left directly (from the LP plan's direct sum and the
slices between its counts and theirs, pairwise), so the result is exact up to the rounding
of those sums (~1e-15 relative): only plans whose FIT left lies within rounding of
``B(1+1e-9)`` may be judged either way — the limit of any float test of the bound.

Cost: one sort of ``f`` (a float64 copy) and ``P`` (n + 1 float64) shared by all
targets — 16 B per structure besides the result, below the former greedy's per-step
int32 sorts (12 B) plus their sort temporaries; the core is small (10³–4·10³ counts per
step at 10⁸ lognormal structures, < 1 s) unless many structures sit exactly at two break ratios at once
(then it grows with the product of their numbers; still exact, enumerated in bounded
chunks).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from ..errors import require
from .kernels import blocked_sum, compensated_prefix_sums, core_plans

RELATIVE_TOLERANCE = 1e-9  # FIT bound tolerance of every plan (feasible iff left ≤ B·(1 + 1e-9))
_U = np.finfo(np.float64).eps / 2  # unit roundoff
_CHUNK = 1 << 16  # core combinations evaluated at a time (bounded memory)


def integer_weights(steps: np.ndarray) -> tuple[np.ndarray, float]:
    """Step costs as integers times a unit: ``(w int64 (S,), unit)``, ``w·unit ≈ steps``
    (rational with denominator ≤ 10⁴, checked to 1e-9 relative)."""
    fracs = [Fraction(float(x)).limit_denominator(10**4) for x in steps]
    for x, q in zip(steps.tolist(), fracs):
        require(q > 0 and abs(float(q) - x) <= 1e-9 * x, "area", f"step {x!r} is not a positive ratio of small integers",
                "area factors increasing by multiples of a common unit (denominator ≤ 10⁴)")
    den = math.lcm(*(q.denominator for q in fracs))
    num = [q.numerator * (den // q.denominator) for q in fracs]
    g = math.gcd(*num)
    return np.array([x // g for x in num], dtype=np.int64), g / den


class SortedFit:
    """FIT of every structure sorted, kept sparse: ``a`` (z,) float64 the positive FIT
    ascending (``z ≤ n``; the ``n − z`` structures of FIT 0 are implied, in front of them),
    ``P`` (z + 1,) float64 with ``P[k]`` the sum of the ``k`` largest (compensated,
    :func:`compensated_prefix_sums`), ``total = P[z]`` and ``err`` (bound on the rounding
    of any prefix sum). Zeros add nothing to a compensated sum (``s`` and ``c`` stay), so
    the prefix sum of ``k > z`` is ``P[z]``: :meth:`prefix` is exactly the dense array's.
    Most structures of a large image have FIT 0 (A4 at G = 64: the words without Phase-1
    rows), and the sort then costs 16 B per structure of positive FIT only."""

    def __init__(self, f: np.ndarray):
        n = f.size
        self.n = n
        self.a = np.sort(_positive(f))
        self.z = self.a.size
        self.P = np.empty(self.z + 1)
        compensated_prefix_sums(self.a[::-1], self.P)
        self.total = float(self.P[self.z])
        self.err = 4 * _U * self.total + 2 * n * _U * _U * self.total

    def prefix(self, k):
        """Sum of the ``k`` largest FIT (``k`` an int or int64 array, ``0 ≤ k ≤ n``)."""
        return self.P[np.minimum(k, self.z)]

    def count_at_least(self, x: float) -> int:
        """Structures of FIT ``≥ x``."""
        return self.n if x <= 0.0 else self.z - int(np.searchsorted(self.a, x, "left"))

    def threshold(self, k: int) -> tuple[float, int]:
        """``(v, m)`` for the ``k`` largest (0 < k < n): ``v`` the ``k``-th largest FIT, ``m``
        how many structures of FIT exactly ``v`` are among them."""
        if k > self.z:
            return 0.0, k - self.z
        v = float(self.a[self.z - k])
        return v, k - (self.z - int(np.searchsorted(self.a, v, "right")))

    def ascending_sum(self, lo: int, hi: int) -> float:
        """``np.sum`` of the dense ascending array's ``[lo, hi)`` slice, bit for bit: its
        zeros are virtual (:func:`~cefsim.analysis.kernels.blocked_sum`'s tree of
        numpy's pairwise sum, zero leaves 0.0, the one mixed leaf built)."""
        zeros = self.n - self.z
        if hi <= zeros:
            return 0.0
        if lo >= zeros:
            return float(np.sum(self.a[lo - zeros : hi - zeros]))

        def leaf(i: int, j: int) -> float:
            i, j = lo + i, lo + j
            if j <= zeros:
                return 0.0
            if i >= zeros:
                return np.sum(self.a[i - zeros : j - zeros])
            return np.sum(np.concatenate([np.zeros(zeros - i), self.a[: j - zeros]]))

        return blocked_sum(leaf, hi - lo)

    def segment(self, k0: int, k1: int) -> float:
        """Sum of the structures ranked ``k0 … k1 − 1`` (largest first), pairwise."""
        return self.ascending_sum(self.n - k1, self.n - k0) if k1 > k0 else 0.0

    def left_exact(self, k: np.ndarray, factor: np.ndarray) -> float:
        """FIT left with ``k[j−1]`` structures at technique ≥ j, summed slice by slice
        (pairwise, no cancellation)."""
        n, S = self.n, k.size
        bounds = [n] + [int(x) for x in k] + [0]  # top counts: technique t holds ranks [k_{t+1}, k_t)
        left = 0.0
        for t in range(S + 1):
            lo, hi = n - bounds[t], n - bounds[t + 1]
            if hi > lo:
                left += float(factor[t]) * self.ascending_sum(lo, hi)
        return left


def _positive(f: np.ndarray, block: int = 1 << 22) -> np.ndarray:
    """The positive entries of ``f`` (block by block: no (n,) mask or index array)."""
    return np.concatenate([f[i : i + block][f[i : i + block] > 0.0] for i in range(0, f.size, block)] or [f[:0]])


def cheapest_counts(sf: SortedFit, area: np.ndarray, factor: np.ndarray, bound: float) -> tuple[np.ndarray, bool]:
    """Optimal monotone plan for one bound: ``(k int64 (S,), feasible)`` with ``k[j−1]``
    the number of structures (largest FIT first) at technique ≥ j. Infeasible bounds
    (even the strongest technique everywhere is over) give every structure the strongest."""
    S, n = area.size - 1, sf.n
    btol = float(bound) * (1 + RELATIVE_TOLERANCE)
    if sf.total <= btol:
        return np.zeros(S, dtype=np.int64), True
    if sf.left_exact(np.full(S, n), factor) > btol:
        return np.full(S, n, dtype=np.int64), False
    w, _ = integer_weights(area[1:] - area[:-1])
    g = factor[:-1] - factor[1:]
    require(bool(np.all(g > 0)), "factor", "residual FIT factors must decrease", "factor[t] > factor[t+1]")
    ratio = g / w
    require(bool(np.all(ratio[1:] < ratio[:-1])), "area", "technique steps are not convex",
            "gain per area decreasing from step to step")
    return _Search(sf, w, g, factor, btol).run(), True


class _Search:
    """One bound's core search (module docstring); all counts are ``k`` (top structures)."""

    def __init__(self, sf: SortedFit, w: np.ndarray, g: np.ndarray, factor: np.ndarray, btol: float):
        self.sf, self.w, self.g, self.factor, self.btol = sf, w, g, factor, btol
        self.S, self.n = w.size, sf.n
        self.left_K = None
        self.G = sf.total - btol
        self.E = 2.0 * (sf.err + 8 * _U * (sf.total + btol))  # bound on |computed − true| FIT left

    # --- evaluation on P ---------------------------------------------------------
    def cost(self, ks: np.ndarray) -> np.ndarray:
        return ks @ self.w

    def counts_at(self, rho: float) -> np.ndarray:
        """LP counts at break ratio ``rho``: structures whose step-j gain per area ≥ rho."""
        return np.array([self.sf.count_at_least(rho / r) for r in (self.g / self.w).tolist()], dtype=np.int64)

    def gain(self, ks: np.ndarray) -> float:
        return float(np.dot(self.g, self.sf.prefix(ks)))

    def break_ratio(self) -> float:
        """Largest ``ρ`` whose upgrades (gain per area ≥ ρ) reach the gain ``G`` (bisection
        in log space; any ``ρ`` gives a valid bound, this one the LP's)."""
        positive, ratio = self.sf.a, self.g / self.w
        lo, hi = float(positive[0]) * float(ratio[-1]), float(positive[-1]) * float(ratio[0])
        if self.gain(self.counts_at(hi)) >= self.G:
            return hi
        for _ in range(200):  # invariant: gain(lo) ≥ G > gain(hi)
            mid = math.sqrt(lo * hi)
            if not lo < mid < hi:
                break
            if self.gain(self.counts_at(mid)) >= self.G:
                lo = mid
            else:
                hi = mid
        return lo

    def D(self, j: int, k: np.ndarray) -> np.ndarray:
        """Reduced cost ``D_j(k)`` (units) of step j at count ``k`` against the anchor."""
        prefix, K = self.sf.prefix, int(self.K[j])
        return self.w[j] * (k - K) - self.lam * self.g[j] * (prefix(k) - prefix(K))

    def window(self, j: int, limit: float) -> tuple[int, int]:
        """Counts ``k`` of step j with ``D_j(k) ≤ limit``: the interval ``[lo, top]``
        around ``K_j`` (as bounds: the free step's may be all ``n + 1`` counts)."""
        K, n = int(self.K[j]), self.n
        lo, hi = K, n  # last k ≥ K with D ≤ limit
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.D(j, np.array(mid)) <= limit:
                lo = mid
            else:
                hi = mid - 1
        top = lo
        lo, hi = 0, K  # first k ≤ K with D ≤ limit
        while lo < hi:
            mid = (lo + hi) // 2
            if self.D(j, np.array(mid)) <= limit:
                hi = mid
            else:
                lo = mid + 1
        return lo, top

    def left_near(self, ks: np.ndarray) -> float:
        """FIT left of plan ``ks`` summed directly, from the anchor plan ``K`` (summed once
        over all structures) and the slices between ``K_j`` and ``k_j`` (cost ~|k − K|);
        over all structures when those slices are far or heavy (no cancellation)."""
        if self.S == 1 or int(np.abs(ks - self.K).sum()) > self.n // 8:  # far from the anchor
            return self.sf.left_exact(ks, self.factor)
        if self.left_K is None:
            self.left_K = self.sf.left_exact(self.K, self.factor)
        moved = [(-1.0 if k >= K else 1.0) * self.g[j] * self.sf.segment(min(k, K), max(k, K))
                 for j, (k, K) in enumerate(zip(ks.tolist(), self.K.tolist()))]
        if sum(abs(x) for x in moved) > 1e3 * (self.left_K + self.btol):  # would cancel: sum it all
            return self.sf.left_exact(ks, self.factor)
        return self.left_K + sum(moved)

    # --- the search ----------------------------------------------------------------
    def run(self) -> np.ndarray:
        S, n, w = self.S, self.n, self.w
        if S == 1:  # one step: the smallest feasible count is the whole search
            self.lam, self.slack, self.K = 0.0, 0.0, np.zeros(1, dtype=np.int64)
            return self.core(math.inf, None)[2]
        rho = self.break_ratio()
        self.lam = 1.0 / rho
        self.K = self.counts_at(rho)
        L = float(self.cost(self.K[None, :])[0]) - self.lam * (self.gain(self.K) - self.G)
        sf_total = self.sf.total
        # rounding of L and of every D_j (units): λ·(FIT error of P) plus a few ulps of the
        # magnitudes involved (integer costs ≤ Σw·n, λ·FIT ≤ λ·total)
        self.slack = self.lam * 2 * self.E + 16 * _U * (1.0 + abs(L) + float(w.sum()) * n + self.lam * sf_total)
        L_low = L - self.slack
        best = None  # (cost, FIT left, ks)
        gamma = 0.25  # a small core first: its best plan usually is the optimum, so the next pass is the closing one
        cap = float(w.sum()) * n - L_low  # the core then holds the strongest technique everywhere
        while True:
            best = self.core(gamma, best)
            if best is None and gamma >= cap:  # the all-strongest plan is feasible and in this core
                raise RuntimeError("SIL plan search: no feasible plan in the complete core")
            if best is not None:
                cap = min(cap, best[0] - L_low)
                if best[0] <= L_low + gamma:
                    return best[2]
            if gamma >= cap:
                return best[2]
            gamma = min(4 * gamma, cap)

    def core(self, gamma: float, best):
        """Best plan (cost, FIT left, counts) among the core ``Σ D ≤ gamma`` (and ``best``)."""
        S, n = self.S, self.n
        limit = gamma + S * self.slack
        bounds = [self.window(j, limit) for j in range(S)]
        free = int(np.argmax([top - lo + 1 for lo, top in bounds]))
        enum = [j for j in range(S) if j != free]
        windows = {j: np.arange(bounds[j][0], bounds[j][1] + 1, dtype=np.int64) for j in enum}  # enumerated
        uncertain = []
        big = np.iinfo(np.int64).max
        for ks, _ in self._combos(enum, windows, limit):
            full = np.zeros((ks.shape[0], S), dtype=np.int64)
            full[:, enum] = ks
            ok = np.ones(ks.shape[0], dtype=bool)
            for j in range(S - 1):  # counts nest: k_1 ≥ k_2 ≥ … (the free step's bounds below)
                if j != free and j + 1 != free:
                    ok &= full[:, j] >= full[:, j + 1]
            lower = full[:, free + 1] if free + 1 < S else np.zeros(ks.shape[0], dtype=np.int64)
            upper = full[:, free - 1] if free > 0 else np.full(ks.shape[0], n, dtype=np.int64)
            ok &= lower <= upper
            full, lower, upper = full[ok], lower[ok], upper[ok]
            if not full.size:
                continue
            k_maybe, k_sure, row, cost, left, maybe = core_plans(
                full, free, lower, upper, self.sf.P, self.g, self.w, self.sf.total,
                self.btol + self.E, self.btol - self.E,
                best[0] if best is not None else big, best[1] if best is not None else math.inf)
            if row >= 0:
                ks_best = full[row].copy()
                ks_best[free] = k_sure[row]
                best = (int(cost), float(left), ks_best)
            if maybe.any():
                cand = full[maybe]
                cand[:, free] = k_maybe[maybe]
                uncertain.append((cand, np.minimum(k_sure[maybe], upper[maybe] + 1)))
        for cand, stop in uncertain:  # settle plans only within float error of the bound
            for row, k_end in zip(cand, stop.tolist()):
                ks = row.copy()
                while ks[free] < k_end and (best is None or int(self.cost(ks[None, :])[0]) < best[0]):
                    left = self.left_near(ks)
                    if left <= self.btol:
                        best = (int(self.cost(ks[None, :])[0]), left, ks.copy())
                        break
                    ks[free] += 1
        return best

    def _combos(self, enum: list[int], windows: dict[int, np.ndarray], limit: float):
        """Counts of the enumerated steps (m, len(enum)) with ``Σ D ≤ limit``, in chunks."""
        ks, ds = np.zeros((1, 0), dtype=np.int64), np.zeros(1)
        yield from self._extend(ks, ds, enum, windows, limit)

    def _extend(self, ks, ds, enum, windows, limit):
        if not enum:
            yield ks, ds
            return
        j, rest = enum[0], enum[1:]
        kv = windows[j]
        dv = self.D(j, kv)
        step = max(1, _CHUNK // max(kv.size, 1))
        for start in range(0, ds.size, step):
            tot = ds[start : start + step, None] + dv[None, :]
            rows, cols = np.nonzero(tot <= limit)
            if rows.size:
                yield from self._extend(np.column_stack([ks[start + rows], kv[cols]]), tot[rows, cols], rest, windows, limit)


def techniques_from_counts(f: np.ndarray, k: np.ndarray, thresholds: list[tuple[float, int]]) -> np.ndarray:
    """Technique per structure (int8 (n,)) of a monotone plan: a structure is at technique
    ≥ j when it is among the ``k[j−1]`` first in the order (FIT descending, lower index
    first among equal FIT); ``thresholds[j−1]`` is :meth:`SortedFit.threshold` of that
    count (so the sorted copy can be freed before these per-structure passes)."""
    n = f.size
    tech = np.zeros(n, dtype=np.int8)
    for kj, (v, ties) in zip(k.tolist(), thresholds):
        if kj <= 0:
            continue
        if kj >= n:
            tech += 1
            continue
        tech += f > v
        _add_first_equal(tech, f, v, ties)
    return tech


def _add_first_equal(tech: np.ndarray, f: np.ndarray, v: float, m: int, block: int = 1 << 20) -> None:
    """``tech += 1`` on the ``m`` lowest-index structures with ``f == v`` (block by block,
    so no index array of all ties is built)."""
    for start in range(0, f.size, block):
        if m <= 0:
            return
        eq = f[start : start + block] == v
        c = int(np.count_nonzero(eq))
        if c <= m:
            tech[start : start + block] += eq
        else:
            idx = np.flatnonzero(eq)[:m]
            tech[start + idx] += 1
            c = m
        m -= c
