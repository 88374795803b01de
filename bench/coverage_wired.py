"""Tails of the cef-aware relative-margin interval a campaign reports (issue 11).

The campaigns of tests/cefsim/test_coverage_campaign.py (jaco2, 24 motions, G = 8, D4,
20 environments, relative margin 0.2), cef-aware, 200 seeds per accelerator, once as
the single-shot pilot (max_rounds 1: the margin is not met) and once with the default
rounds (max_rounds 10: it is). Prints how often the golden exact value lies below the
reported ``ci_low`` and above ``ci_high`` (nominal 2.5 % = 5 of 200 each), and the same
for one candidate lower end: Clopper–Pearson on the design-effective size of the whole
stratified estimate (Korn & Graubard 1998), ``n* = p̂(1−p̂) / Σ W_h² p̂_h(1−p̂_h)/n*_h``
with the groups' design-effective sizes ``n*_h`` the report already uses (the upper end
left as reported).

    PYTHONPATH=$PWD python bench/coverage_wired.py [seeds]     (~3 min on 2 loaded cores)
"""

from __future__ import annotations

import sys
import tempfile
import time

import numba
import numpy as np

from cefsim.analysis.phase2 import round_state, tally
from cefsim.analysis.stats import clopper_pearson, design_effective_size
from cefsim.spec import parse_spec
from cefsim.store import ArtifactStore
from tests.cefsim.test_coverage_campaign import ACCELERATORS, LABEL, SPEC, Case
from cefsim import campaign as cc


def candidate_low(case: Case, s, plans, counts) -> float:
    """Clopper–Pearson lower end on the overall design-effective size."""
    plan = plans[0]
    totals = tally(plan, case.phase1, counts, case.image)
    zero_rows = int(case.phase1.summary.cef_rows[0])
    H = plan.group_cef.size
    state = round_state(plan, cc.density_round_config(s, LABEL), zero_rows, (np.zeros(H, np.int64),), totals)
    g, t = state.groups, state.tally
    m = t.sampled
    with np.errstate(invalid="ignore", divide="ignore"):  # as group_intervals
        p = np.where(t.n_eval > 0, t.sdc / np.maximum(t.n_eval, 1), 0.0)
        env = np.where(m > 0, t.n_eval / np.maximum(m, 1), 1.0)
        mean_sq = np.where(m > 0, t.sdc_sq / np.maximum(env, 1.0) ** 2 / np.maximum(m, 1), 0.0)
        n_eff = design_effective_size(p, mean_sq, m, g.population, env)
        var_h = np.where(np.isfinite(n_eff) & (n_eff > 0), p * (1.0 - p) / n_eff, 0.0)
    w = g.weights
    est, var = float(np.dot(w, p)), float(np.sum(w**2 * var_h))
    if est <= 0.0 or var <= 0.0:
        return est
    n_all = est * (1.0 - est) / var
    return float(clopper_pearson(np.array([est * n_all]), np.array([n_all]), 0.95)[0][0])


def main(seeds: int = 200) -> None:
    numba.set_num_threads(1)
    store = ArtifactStore(tempfile.mkdtemp(prefix="cefsim-coverage-"))
    print(f"cef-aware, relative margin {SPEC['error_margin']}, {seeds} seeds; exact < low | exact > high "
          f"(nominal {0.025 * seeds:g} each)")
    for name in ACCELERATORS:
        t0 = time.perf_counter()
        case = Case(name, store)
        exact = case.golden.exact
        for max_rounds in (1, 10):
            below = above = cand_below = 0
            rounds = []
            for seed in range(seeds):
                s = parse_spec({**SPEC, "accelerator": name, "mode": "cef-aware", "seed": seed,
                                "max_rounds": max_rounds})
                plans, counts = case.rounds(s)
                entry = case.density(s, (plans, counts))
                p = entry["p_sdc"]
                below += exact < p["ci_low"]
                above += exact > p["ci_high"]
                cand_below += exact < candidate_low(case, s, plans, counts)
                rounds.append(len(plans))
            print(f"{name} max_rounds {max_rounds:2d} (rounds {min(rounds)}-{max(rounds)}): reported {below:3d} | "
                  f"{above:3d}  covered {seeds - below - above}/{seeds};  candidate lower end {cand_below:3d} | "
                  f"{above:3d}  covered {seeds - cand_below - above}/{seeds}   [{time.perf_counter() - t0:.0f} s]")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
