"""Confidence intervals for SDC-C probabilities (SPEC §6).

Conventions (documented in ``docs`` of the report as ``interval_method``):

* **Per group** (a stratum of ``N`` bits of which ``n`` were measured, mean observed
  per-bit SDC-C fraction ``p̂``): Wilson score interval with the *bit* as the sampling
  unit, the model Leveugle's sample size is planned for. Per-bit fractions lie in
  [0, 1], so their variance is at most ``p(1−p)``: the interval is conservative. A finite
  population correction enters as the effective size ``n·(N−1)/(N−n)``; a fully
  enumerated group has an interval of zero width. When no SDC-C was seen (``p̂ = 0``) the
  upper end is the exact one-sided Clopper–Pearson bound ``1 − α^(1/n_eff)``,
  ``α = 1 − c`` (the "rule of three" ``≈ 3/n`` at 95 %).
* **Overall** (``P = Σ_h W_h p̂_h``, ``W_h = N_h/N``): MOVER (method of variance estimates
  recovery, Zou & Donner 2008) over the per-group intervals:
  ``L = P − sqrt(Σ W_h² (p̂_h − l_h)²)``, ``U = P + sqrt(Σ W_h² (u_h − p̂_h)²)``. It keeps
  the asymmetry of the Wilson/Clopper–Pearson ends and gives zero-failure groups their
  upper bound, which a plain stratified normal interval would drop.
* **Uniform mode** samples genuine Bernoulli (bit, environment) pairs, so its overall and
  per-group intervals are exact Clopper–Pearson intervals on the pair counts (Wilson
  under-covers at the handful of SDC-C a uniform sample of a rare event sees).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from .sampling import normal_quantile

INTERVAL_METHOD = (
    "per group: Wilson score interval, bit as sampling unit, finite-population "
    "effective size n(N-1)/(N-n), exact one-sided Clopper-Pearson upper bound when no "
    "SDC-C was seen; overall: MOVER combination of the group intervals with weights N_h/N; "
    "uniform mode: exact Clopper-Pearson on the (bit, environment) pair counts"
)


def effective_size(n: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Finite-population effective sample size ``n(N−1)/(N−n)`` (``inf`` when ``n = N``).

    Parameters
    ----------
    n, N : int arrays, same shape
        Measured and total units per stratum, ``0 < n ≤ N``.
    """
    n = np.asarray(n, dtype=np.float64)
    N = np.asarray(N, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n >= N, np.inf, n * (N - 1.0) / np.maximum(N - n, 1.0))


def wilson_interval(p_hat: np.ndarray, n_eff: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval, vectorized; zero-failure strata get the Clopper–Pearson bound.

    Parameters
    ----------
    p_hat : float array, shape (H,)
        Observed proportions in [0, 1].
    n_eff : float array, shape (H,)
        Effective sample sizes (> 0, ``inf`` for an exact value).
    confidence : float
        Two-sided confidence level; the zero-failure upper bound is one-sided at this level.

    Returns
    -------
    (low, high) : float arrays, shape (H,)
    """
    p = np.asarray(p_hat, dtype=np.float64)
    n = np.asarray(n_eff, dtype=np.float64)
    z2 = normal_quantile(confidence) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(np.isinf(n), 0.0, z2 / n)
        centre = (p + r / 2.0) / (1.0 + r)
        half = np.sqrt(r * p * (1.0 - p) + r * r / 4.0) / (1.0 + r)
        cp_upper = np.where(np.isinf(n), 0.0, 1.0 - (1.0 - confidence) ** (1.0 / n))
    low = np.clip(centre - half, 0.0, p)
    high = np.clip(centre + half, p, 1.0)
    zero = p <= 0.0
    return np.where(zero, 0.0, low), np.where(zero, cp_upper, high)


def mover_interval(
    weights: np.ndarray, p_hat: np.ndarray, low: np.ndarray, high: np.ndarray
) -> tuple[float, float, float]:
    """MOVER interval of the weighted sum ``Σ w_h p̂_h`` of independent stratum estimates.

    Parameters
    ----------
    weights, p_hat, low, high : float arrays, shape (H,)

    Returns
    -------
    (estimate, low, high) : floats, clipped to [0, 1].
    """
    w = np.asarray(weights, dtype=np.float64)
    p = np.asarray(p_hat, dtype=np.float64)
    est = float(np.dot(w, p))
    lo = est - float(np.sqrt(np.sum((w * (p - low)) ** 2)))
    hi = est + float(np.sqrt(np.sum((w * (high - p)) ** 2)))
    return est, max(0.0, lo), min(1.0, hi)


def clopper_pearson(k: np.ndarray, n: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact two-sided Clopper–Pearson interval for ``k`` successes in ``n`` Bernoulli trials;
    ``k = 0`` gets the one-sided upper bound ``1 − α^(1/n)`` (vectorized, ``n > 0``)."""
    k = np.asarray(k, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore"):
        low = np.where(k > 0, stats.beta.ppf(alpha / 2, k, n - k + 1), 0.0)
        high = np.where(k < n, stats.beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    return np.nan_to_num(low), np.where(k > 0, np.nan_to_num(high, nan=1.0), 1.0 - alpha ** (1.0 / n))
