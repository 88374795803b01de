""""CEF over X": comparisons of FIT-reduction curves and the paper's pooling (SPEC §8).

A curve is the dict of :func:`cefsim.analysis.mitigation.fit_reduction_curve`:
``fraction`` (protected fraction of bits, ascending) and ``fit_left`` (FIT of the
unprotected rest) lists of one length; ``fit_left[0]`` (nothing protected) is the
unprotected FIT. Between points the FIT left is interpolated linearly in the fraction.

* ``ratio(f) = reduction_cef(f) / reduction_X(f)`` with ``reduction(f) = FIT / FIT_left(f)``,
  i.e. ``FIT_left_X(f) / FIT_left_cef(f)`` when both curves start from the same FIT: how
  many times lower the FIT is when the same fraction is protected by CEF instead of X.
  It is infinite where only cef has removed every failure and undefined where both have.
* The paper's "on average (geometric mean)" (§6.2) is the geometric mean of the finite
  ratios over the grid ``f = 0.01, 0.02, …, 0.99`` (:data:`MEAN_GRID`), reported with the
  number of points it used and the fraction where each curve's FIT left reaches 0.
* Pooled as the paper pools (§1, §6.2): one figure per accelerator (geometric mean of its
  curves' means, e.g. over densities or campaigns), then the geometric mean across the
  accelerators of :data:`PAPER_POOLS` per heuristic: uniform over A1, A2, A3_scaled, A4
  (52.35, 2.46, 18.89, 9.41 → 12.30×), bit position over A1, A2 (52.35, 1.76 → 9.60×),
  access frequency over A3_scaled, A4 (1.90, 9.41 → 4.23×).
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

from ..errors import require

FIXED_FRACTIONS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
MEAN_GRID = tuple(round(i / 100, 2) for i in range(1, 100))
PAPER_POOLS: dict[str, tuple[str, ...]] = {
    "uniform": ("A1", "A2", "A3_scaled", "A4"),
    "bit_position": ("A1", "A2"),
    "access_frequency": ("A3_scaled", "A4"),
}
# The paper's per-accelerator "CEF over X" (§6.2) and pooled claims (§1), for reports.
PAPER_PER_ACCELERATOR: dict[str, dict[str, float]] = {
    "uniform": {"A1": 52.35, "A2": 2.46, "A3_scaled": 18.89, "A4": 9.41},
    "bit_position": {"A1": 52.35, "A2": 1.76},
    "access_frequency": {"A3_scaled": 1.90, "A4": 9.41},
}
PAPER_POOLED = {"uniform": 12.3, "bit_position": 9.6, "access_frequency": 4.2}


def _points(curve: Mapping) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(curve["fraction"], dtype=np.float64)
    left = np.asarray(curve["fit_left"], dtype=np.float64)
    require(f.size == left.size and f.size >= 2, "curve", "fraction and fit_left differ or are too short",
            "two or more points")
    require(bool(np.all(np.diff(f) >= 0)), "curve", "fractions are not ascending", "ascending fractions")
    return f, left


def fit_left_at(curve: Mapping, fractions) -> np.ndarray:
    """FIT left at protected fractions (float array), linear between the curve's points."""
    f, left = _points(curve)
    keep = np.concatenate([[True], np.diff(f) > 0])  # a repeated fraction keeps its first point
    return np.interp(np.asarray(fractions, dtype=np.float64), f[keep], left[keep])


def zero_fraction(curve: Mapping) -> float | None:
    """Smallest protected fraction of the curve's points where no FIT is left (``None`` if never)."""
    f, left = _points(curve)
    zero = np.flatnonzero(left <= 0.0)
    return float(f[zero[0]]) if zero.size else None


def ratio_at(cef_curve: Mapping, other_curve: Mapping, fractions) -> np.ndarray:
    """``reduction_cef(f) / reduction_X(f)`` (float array; ``inf`` where only cef leaves no
    FIT, ``nan`` where neither does)."""
    total_c = float(np.asarray(cef_curve["fit_left"], dtype=np.float64)[0])
    total_o = float(np.asarray(other_curve["fit_left"], dtype=np.float64)[0])
    lc, lo = fit_left_at(cef_curve, fractions), fit_left_at(other_curve, fractions)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (lo / total_o) / (lc / total_c) if total_c > 0 and total_o > 0 else np.full(lc.shape, np.nan)


def geometric_mean(values: Iterable[float]) -> float | None:
    """Geometric mean of the finite positive values (``None`` if there are none)."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v) & (v > 0)]
    return float(np.exp(np.mean(np.log(v)))) if v.size else None


def compare_curves(cef_curve: Mapping, other_curve: Mapping, grid=MEAN_GRID, fixed=FIXED_FRACTIONS) -> dict:
    """"CEF over X" for one pair of curves.

    Returns
    -------
    dict ``{at, mean, points, grid_points, grid, zero_at}``: ``at`` the ratio at each
    fixed fraction (``None`` where not finite), ``mean`` the geometric mean of the finite
    ratios on ``grid`` using ``points`` of its ``grid_points``, ``zero_at`` the fraction
    where each curve reaches FIT 0 (``{"cef": f or None, "other": f or None}``).
    """
    at = ratio_at(cef_curve, other_curve, fixed)
    on_grid = ratio_at(cef_curve, other_curve, grid)
    finite = on_grid[np.isfinite(on_grid) & (on_grid > 0)]
    return {
        "at": {f"{f:g}": (float(r) if np.isfinite(r) else None) for f, r in zip(fixed, at)},
        "mean": geometric_mean(finite),
        "points": int(finite.size),
        "grid_points": len(grid),
        "grid": "0.01 to 0.99 step 0.01" if tuple(grid) == MEAN_GRID else [float(x) for x in grid],
        "zero_at": {"cef": zero_fraction(cef_curve), "other": zero_fraction(other_curve)},
    }


def per_accelerator(rows: Iterable[tuple[str, str, float | None]]) -> dict[str, dict[str, float | None]]:
    """``{heuristic: {accelerator: geometric mean}}`` of ``(accelerator, heuristic, mean)``
    rows (one per curve pair: density, campaign); rows with no finite mean are skipped."""
    grouped: dict[str, dict[str, list[float]]] = {}
    for acc, heuristic, value in rows:
        grouped.setdefault(heuristic, {}).setdefault(acc, [])
        if value is not None and math.isfinite(value) and value > 0:
            grouped[heuristic][acc].append(float(value))
    return {h: {a: geometric_mean(v) for a, v in accs.items()} for h, accs in grouped.items()}


def pool(per_acc: Mapping[str, Mapping[str, float | None]], pools: Mapping[str, tuple[str, ...]] = PAPER_POOLS) -> dict:
    """The paper's pooled "CEF over X": per heuristic, the geometric mean over its pool's
    accelerators of the per-accelerator figures.

    Returns ``{heuristic: {value, accelerators, missing}}`` — ``accelerators`` those used,
    ``missing`` those of the pool without a figure (``value`` is over the rest, ``None``
    if none).
    """
    out = {}
    for heuristic, accs in pools.items():
        figures = per_acc.get(heuristic, {})
        have = [a for a in accs if figures.get(a) is not None]
        out[heuristic] = {
            "value": geometric_mean(figures[a] for a in have),
            "accelerators": have,
            "missing": [a for a in accs if a not in have],
        }
    return out
