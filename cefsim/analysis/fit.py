"""FIT rate (SPEC §7, paper Eq. 2) and IEC 61508 safety integrity levels."""

from __future__ import annotations

MBIT = 2**20
DEFAULT_FIT_RAW = 20.49
# IEC 61508 upper bounds on the dangerous failure rate, in FIT, for SIL 1..4.
SIL_BOUNDS: dict[int, float] = {1: 10_000.0, 2: 1_000.0, 3: 100.0, 4: 10.0}


def fit_rate(bits_cdm: int, p_sdc: float, fit_raw: float, reuse_n: int) -> float:
    """Eq. 2: ``FIT_CDM = |bits_CDM| [Mb] · P(SDC-C_CDM) · FIT_raw [FIT/Mb] · N``.

    ``|bits_CDM|`` is given in bits and converted with 1 Mb = 2^20 bits.
    """
    return float(bits_cdm) / MBIT * float(p_sdc) * float(fit_raw) * float(reuse_n)


def sil_level(fit: float) -> int:
    """Highest SIL whose IEC 61508 bound the FIT rate meets (``fit ≤ bound``), 0 if none."""
    return max((level for level, bound in SIL_BOUNDS.items() if fit <= bound), default=0)


def fit_summary(bits_cdm: int, p_sdc: dict, fit_raw: float, reuse_n: int) -> dict:
    """FIT estimate and interval plus SILs for a ``p_sdc`` dict ``{estimate, ci_low, ci_high}``.

    ``sil`` is judged on the **upper** end of the FIT interval (what a safety case may
    claim at the campaign's confidence); ``sil_estimate`` on the point estimate.
    FIT is linear in ``P(SDC)``, so the interval maps end to end.
    """
    fit = {k: fit_rate(bits_cdm, p_sdc[k], fit_raw, reuse_n) for k in ("estimate", "ci_low", "ci_high")}
    return {"fit": fit, "sil": sil_level(fit["ci_high"]), "sil_estimate": sil_level(fit["estimate"])}
