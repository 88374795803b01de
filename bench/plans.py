"""SIL plans: the former greedy (upgrades by gain per area, `greedy_techniques`) against
the exact solver (`mitigation_plans`, cefsim.analysis.knapsack) on the same latch FIT.

    PYTHONPATH=$PWD .venv/bin/python bench/plans.py                      # 10^6 and 10^7 structures
    PYTHONPATH=$PWD .venv/bin/python bench/plans.py --sizes 1000000 --sigmas 2
    PYTHONPATH=$PWD .venv/bin/python bench/plans.py --sizes 100000000 --sigmas 2.5 --exact-only   # paper scale

FIT per structure is lognormal (heavy-tailed, ``--sigmas``) scaled to ``--total`` FIT, so
every SIL bound (10⁴ … 10 FIT) needs upgrades. Each solver runs in its own forked child
of this process (same input array, inherited copy-on-write): wall time, peak RSS
(``resource.getrusage`` of the child) and its growth over the child's start. Printed per
plan: extra area (Σ(area − 1) / n, in % of storage) of both, and the exact plan's saving.
The exact child's peak includes ``mitigation_plans``' own summaries (``f·factor[t]``, 16 B
per structure at a time, as before this solver).
"""

from __future__ import annotations

import argparse
import os
import pickle
import resource
import time

import numpy as np

from cefsim.analysis.fit import SIL_BOUNDS
from cefsim.analysis.mitigation import greedy_techniques, mitigation_plans, technique_table

ACCELERATOR, WORD_BITS = "A1", 15


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _in_child(fn):
    """``fn()`` in a forked child: (result, seconds, peak RSS MiB, RSS at start MiB)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        start = _rss_mib()
        t = time.perf_counter()
        out = fn()
        sec = time.perf_counter() - t
        with os.fdopen(w, "wb") as fh:
            pickle.dump((out, sec, _rss_mib(), start), fh)
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        data = pickle.load(fh)
    os.waitpid(pid, 0)
    return data


def _summaries(techs, f, area, factor):
    return [(float(np.sum(area[t] - 1.0)), float(np.sum(f * factor[t]))) for t in techs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 10_000_000])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[1.5, 2.5], help="lognormal σ of FIT per structure")
    ap.add_argument("--total", type=float, default=2e4, help="total FIT of the structures")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exact-only", action="store_true", help="skip the greedy (paper scale: its sorts need ~28 B/structure)")
    args = ap.parse_args()
    _, area, factor = technique_table(ACCELERATOR, WORD_BITS)
    levels = tuple(SIL_BOUNDS)
    # compile (or load) both solvers' numba kernels before forking, so no child times it
    greedy_techniques(np.array([3e4, 1.0]), accelerator=ACCELERATOR, word_bits=WORD_BITS)
    mitigation_plans(np.array([3e4, 1.0]), accelerator=ACCELERATOR, word_bits=WORD_BITS, storage_share=(1.0, 1.0))
    cheaper = plans = 0
    savings = []
    for n in args.sizes:
        for sigma in args.sigmas:
            f = np.random.default_rng(args.seed).lognormal(0.0, sigma, n)
            f *= args.total / f.sum()
            old = None if args.exact_only else _in_child(lambda: _summaries(
                greedy_techniques(f, accelerator=ACCELERATOR, word_bits=WORD_BITS), f, area, factor))
            new = _in_child(lambda: _summaries([p.technique for p in mitigation_plans(
                f, accelerator=ACCELERATOR, word_bits=WORD_BITS, storage_share=(1.0, 1.0))], f, area, factor))
            print(f"n={n:.0e} sigma={sigma}: total {f.sum():.6g} FIT, max {f.max():.4g}")
            for name, run in (("greedy", old), ("exact", new)):
                if run is not None:
                    _, sec, peak, start = run
                    print(f"  {name:6s} {sec:8.2f} s   peak RSS {peak:8.1f} MiB (+{peak - start:7.1f} over the child's start)")
            if old is None:
                for level, (cb, lb) in zip(levels, new[0]):
                    assert lb <= SIL_BOUNDS[level] * (1 + 1e-9)
                    print(f"  SIL {level}: exact {100 * cb / n:.9f} % ({cb:.2f} area, left {lb:.6g})")
                continue
            for level, (ca, la), (cb, lb) in zip(levels, old[0], new[0]):
                bound = SIL_BOUNDS[level]
                assert lb <= bound * (1 + 1e-9) and cb <= ca + 1e-9, (level, ca, cb)
                plans += 1
                saved = ca - cb
                if saved > 1e-9:
                    cheaper += 1
                    savings.append(saved)
                print(f"  SIL {level}: greedy {100 * ca / n:.9f} % ({ca:.2f} area, left {la:.6g})   "
                      f"exact {100 * cb / n:.9f} % ({cb:.2f}, left {lb:.6g})   saved {saved:.2f} structure-areas")
    print(f"cheaper: {cheaper} of {plans} plans" + (f"; saved {min(savings):.2f} … {max(savings):.2f} area "
                                                    f"(units of one structure's storage)" if savings else ""))


if __name__ == "__main__":
    main()
