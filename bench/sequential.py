"""Relative-margin rounds (SPEC §6) against exhaustive on one case per accelerator.

Exhaustive Phase 2 gives each bit's SDC-C count; cef-aware rounds then measure by
looking those counts up (the fast engine is tested equal to the golden CDM model), and
uniform rounds measure their pairs with the real uniform engine. Prints FI runs, speedup
over exhaustive with and without Phase 1, the interval against the margin and the
measured error, beside the paper's figures (23,000× at 2.5 % error; uniform ~7·10⁶ runs).

    PYTHONPATH=$PWD python bench/sequential.py [motions] [environments] [error_margin]
"""

from __future__ import annotations

import os
import resource
import sys
import time

import numpy as np

from cefsim.accelerators import encode_image
from cefsim.analysis.phase2 import Phase2Plan, plan_phase2, run_phase2_shard
from cefsim.analysis.sequential import (
    CefGroups,
    GroupTally,
    RoundConfig,
    fi_run_counts,
    margin_report,
    measured_error,
    run_rounds,
    run_uniform_rounds,
    uniform_margin_report,
)
from cefsim.environments import generate_environments
from cefsim.phase1 import run_phase1
from cefsim.synthetic import synthetic_motion_set

MAX_FI_RUNS = 10_000_000  # uniform only (on a rare SDC-C it needs ~10^9 pairs); cef-aware uncapped


def main() -> None:
    motions = int(sys.argv[1]) if len(sys.argv) > 1 else 512
    n_env = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
    e = float(sys.argv[3]) if len(sys.argv) > 3 else 0.025
    ms = synthetic_motion_set(motions, 32, 1)
    envs = generate_environments("jaco2", 32, "D2", n_env, 2)
    print(f"synthetic motions {motions}, G=32, D2 {n_env} environments, relative margin {e:.1%}; "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"{'acc':4} {'mode':9} {'rounds':>6} {'fi_runs':>11} {'phase1':>9} {'speedup':>9} {'ph2-only':>9} "
          f"{'estimate':>10} {'half/est':>8} {'met':>4} {'error':>7} {'wall s':>6} {'cpu s':>6}")
    for name in ("A1", "A2", "A4"):
        image = encode_image(name, ms)
        phase1 = run_phase1(image, ms)
        plan = plan_phase2("exhaustive", phase1, image, n_env, seed=3)
        counts = run_phase2_shard(plan, image, ms, envs, phase1=phase1)
        exact = float(counts.sdc.sum()) / (image.fault_sites * n_env)
        cef, _ = phase1.cef_groups()
        row_cef = np.asarray(phase1.cef)
        members = [np.asarray(phase1.site[row_cef == v], dtype=np.int64) for v in cef]
        sdc_of = dict(zip(counts.site.tolist(), counts.sdc.tolist()))
        member_sdc = [np.array([sdc_of.get(s, 0) for s in m.tolist()], dtype=np.int64) for m in members]
        groups = CefGroups(cef, [m.size for m in members], image.fault_sites, n_env)

        def measure(positions):
            h = np.concatenate([np.full(p.size, i) for i, p in enumerate(positions)])
            sdc = np.concatenate([member_sdc[i][p] for i, p in enumerate(positions)])
            return GroupTally.of_bits(h, sdc, n_env, cef.size)

        def measure_pairs(ids):
            uplan = Phase2Plan(
                mode="uniform", label="", fault_sites=image.fault_sites, word_bits=image.word_bits,
                n_environments=n_env, confidence=0.95, error_margin=e, group_cef=cef,
                group_bits=np.zeros_like(cef), group_target=np.zeros_like(cef),
                sites=ids // n_env, pair_env=ids % n_env,
            )
            got = run_phase2_shard(uplan, image, ms, envs, phase1=phase1)
            return int(got.n_eval.sum()), int(got.sdc.sum())

        for mode in ("cef-aware", "uniform"):
            t0, c0 = time.perf_counter(), time.process_time()
            cfg = RoundConfig(seed=3, error_margin=e, max_rounds=20, mode=mode, max_fi_runs=MAX_FI_RUNS if mode == "uniform" else None)
            if mode == "cef-aware":
                state = run_rounds(groups, measure, cfg)
                report = margin_report(state)
            else:
                state = run_uniform_rounds(image.fault_sites, n_env, measure_pairs, cfg)
                report = uniform_margin_report(state)
            runs = fi_run_counts(mode, image.fault_sites, n_env, report["fi_runs"])
            p = report["p_sdc"]
            err = measured_error(p["estimate"], exact)["rel_error"]
            half = report["half_width"] / p["estimate"] if p["estimate"] else float("inf")
            print(f"{name:4} {mode:9} {report['rounds']:6d} {runs['fi_runs']:11d} {runs['fi_runs_phase1']:9d} "
                  f"{runs['speedup']:9.1f} {runs['speedup_phase2']:9.1f} {p['estimate']:10.3e} {half:8.3f} "
                  f"{'yes' if report['met'] else 'no':>4} {err:7.2%} {time.perf_counter() - t0:6.1f} "
                  f"{time.process_time() - c0:6.1f}")
            sizes = [int(np.sum(x)) for x in state.sizes]
            print(f"     round sizes ({'bits' if mode == 'cef-aware' else 'pairs'}): {sizes}", flush=True)
        print(f"{name:4} exhaustive P(SDC) {exact:.3e}, fault sites {image.fault_sites}, "
              f"exhaustive runs {image.fault_sites * n_env}", flush=True)
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"paper: cef-aware 23,000x fewer runs than exhaustive at 2.5 % error (geometric mean), "
          f"uniform ~7e6 runs, exhaustive 1e10")


if __name__ == "__main__":
    main()
