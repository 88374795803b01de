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
from ..errors import require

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


MARGINS = ("relative", "absolute")

DESIGN_INTERVAL_METHOD = (
    "per group: Wilson score interval on the design-effective size p(1-p)/var, var the "
    "sample variance of the per-bit SDC-C fractions over the bits sampled times the "
    "finite-population factor (1-n/N)/n, the size kept between the bits' and the "
    "(bit, environment) pairs' effective sizes; exact one-sided Clopper-Pearson upper bound "
    "on the bits when no SDC-C was seen; overall: upper end by MOVER combination with weights "
    "N_h/N, lower end Clopper-Pearson on the design-effective size of the stratified estimate "
    "p(1-p)/sum(W_h^2 p_h(1-p_h)/n_h) (Korn-Graubard)"
)


def stratified_lower_bound(weights: np.ndarray, p_hat: np.ndarray, n_eff: np.ndarray, confidence: float) -> float:
    """Korn–Graubard lower end of a stratified proportion ``p̂ = Σ W_h p̂_h``: Clopper–Pearson
    at ``p̂ n*`` successes in ``n*`` trials, ``n* = p̂(1−p̂) / Σ W_h² p̂_h(1−p̂_h)/n_h``
    the design-effective size of the whole estimate (Korn & Graubard 1998).

    Parameters
    ----------
    weights, p_hat : float (H,)  stratum weights ``W_h`` and estimates
    n_eff : float (H,)  the strata's effective sizes (``inf``: enumerated, no variance)
    confidence : float  two-sided level (the bound is one-sided at ``(1 + confidence)/2``)

    Returns
    -------
    float in ``[0, p̂]``; ``p̂`` itself when the estimate has no variance.
    """
    w = np.asarray(weights, dtype=np.float64)
    p = np.asarray(p_hat, dtype=np.float64)
    n = np.asarray(n_eff, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        var_h = np.where(np.isfinite(n) & (n > 0), p * (1.0 - p) / n, 0.0)
    est, var = float(np.dot(w, p)), float(np.sum(w**2 * var_h))
    if est <= 0.0 or var <= 0.0:
        return max(est, 0.0)
    trials = est * (1.0 - est) / var
    return min(float(clopper_pearson(np.array([est * trials]), np.array([trials]), confidence)[0][0]), est)


def design_effective_size(
    p_hat: np.ndarray, mean_sq: np.ndarray, n: np.ndarray, N: np.ndarray, environments: np.ndarray
) -> np.ndarray:
    """Effective number of Bernoulli trials behind a group mean of per-bit fractions.

    A bit measured against ``E`` environments gives a fraction ``x_i ∈ [0, 1]``; the
    group estimate ``p̂ = mean(x_i)`` over ``n`` of ``N`` bits has variance
    ``(1 − n/N) s²/n`` with ``s²`` the sample variance of the ``x_i``. The size that gives
    a binomial proportion the same variance is ``p̂(1−p̂)/var`` (Kish's design effect;
    Korn & Graubard 1998). It is kept between the bits' effective size
    ``n(N−1)/(N−n)`` (every ``x_i`` 0 or 1, the worst case) and ``E`` times that (every
    pair independent); a group with one bit or no SDC-C seen gets the bits' size.

    Parameters
    ----------
    p_hat : float (H,)  mean per-bit fraction
    mean_sq : float (H,)  mean of the squared per-bit fractions ``x_i²``
    n, N : int (H,)  bits sampled and bits in the group
    environments : int (H,) or scalar  environments per bit ``E``

    Returns
    -------
    float (H,) — ``inf`` for a fully enumerated group.
    """
    p = np.asarray(p_hat, dtype=np.float64)
    n_f = np.asarray(n, dtype=np.float64)
    bits = effective_size(np.maximum(n, 1), N)
    pairs = bits * np.asarray(environments, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        s2 = np.where(n_f >= 2, n_f / np.maximum(n_f - 1.0, 1.0) * np.maximum(np.asarray(mean_sq) - p * p, 0.0), np.nan)
        var_per_n = s2 / bits  # (1 − n/N) s²/n = s² (N−n)/(n N) ≈ s²/n_eff
        size = np.where(var_per_n > 0, p * (1.0 - p) / var_per_n, pairs)
    size = np.clip(np.nan_to_num(size, nan=0.0, posinf=np.inf), bits, pairs)
    return np.where((p <= 0.0) | (n_f < 2), bits, size)


def interval_margin(estimate: float, low: float, high: float, margin: str, error_margin: float) -> dict:
    """Whether an interval meets the error margin (SPEC §6), and by how much.

    The half-width is the larger of ``estimate − low`` and ``high − estimate`` (both ends
    within the margin). ``relative``: target ``error_margin × estimate``; ``absolute``:
    target ``error_margin``.

    Returns
    -------
    dict ``{margin, error_margin, half_width, target, met, ratio}``; ``ratio`` is
    half-width / target (``met`` iff ≤ 1; ``None`` when the target is 0 and the
    half-width is not — a relative margin around an estimate of 0 is never met by a
    non-zero width).
    """
    require_margin(margin)
    half = max(float(estimate) - float(low), float(high) - float(estimate), 0.0)
    target = float(error_margin) * float(estimate) if margin == "relative" else float(error_margin)
    if target > 0:
        ratio = half / target
    else:
        ratio = 0.0 if half == 0.0 else None
    met = ratio is not None and ratio <= 1.0
    return {"margin": margin, "error_margin": float(error_margin), "half_width": half, "target": target,
            "met": bool(met), "ratio": ratio}


def require_margin(margin: str) -> None:

    require(margin in MARGINS, "margin", f"{margin!r} is unknown", " | ".join(MARGINS))
