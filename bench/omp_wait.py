"""OpenMP wait policy of numba's parallel kernels: libgomp's default (idle threads spin a
while after each parallel region) against ``OMP_WAIT_POLICY=PASSIVE`` (they sleep), which
``cefsim`` sets unless the caller chose one.

    .venv/bin/python bench/omp_wait.py [--repeat N] [--load K]

Two workloads, each run in a fresh process per policy, back to back, ``--repeat`` times:

- ``small``: a tiny campaign of many small kernel calls (jaco2 A4 uniform, 96 motions,
  G = 16, relative margin 0.3: ~11 Phase 2 rounds × 12 shards), as the test suite and a
  service's small shards run it;
- ``large``: Phase 1 of 32,768 synthetic motions at G = 32 on A2 (one long kernel per
  shard), as paper-scale campaigns run it.

``""`` is libgomp's default (it prints "Invalid value for environment variable
OMP_WAIT_POLICY" and uses the default). ``--load K`` starts K busy-looping processes beside each run (a shared machine: other
workers, the API, the suite's processes). Prints wall and CPU seconds and peak RSS of each
run and the ratio default / passive.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import time

SMALL = """
import time
from cefsim.local_executor import run_campaign
from cefsim.spec import parse_spec
spec = {"robot": "jaco2", "accelerator": "A4", "mode": "uniform", "error_margin": 0.3, "max_rounds": 20,
        "motion_set": {"poses": 64, "motions": 96, "grid": 16, "seed": 1},
        "environments": {"densities": ["D4"], "count": 30, "seed": 2}}
run_campaign(parse_spec(spec), n_shards=12)
"""

LARGE = """
from cefsim.accelerators import encode_image
from cefsim.phase1 import run_phase1
from cefsim.synthetic import synthetic_motion_set
ms = synthetic_motion_set(32768, 32, 1)
run_phase1(encode_image("A2", ms), ms)
"""


def _burn() -> None:
    while True:
        pass


def run(code: str, policy: str) -> dict:
    env = {**os.environ, "OMP_WAIT_POLICY": policy}  # "" = libgomp's default
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code], env=env)
    _, status, usage = os.wait4(proc.pid, 0)  # this child's own CPU time and peak RSS
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"workload failed with {proc.returncode}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "peak_gib": usage.ru_maxrss / 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--load", type=int, default=0, help="busy-looping processes beside each run")
    parser.add_argument("--workloads", nargs="+", default=["small", "large"])
    args = parser.parse_args()
    burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
    for b in burners:
        b.start()
    try:
        run(SMALL, "PASSIVE")  # numba's cache warm for both
        results = {}
        for name in args.workloads:
            code = SMALL if name == "small" else LARGE
            for policy in ("", "PASSIVE"):
                runs = [run(code, policy) for _ in range(args.repeat)]
                best = min(runs, key=lambda r: r["wall"])
                results[(name, policy or "default")] = best
                print(f"{name:6s} {policy or 'default':8s} wall {best['wall']:7.2f} s  cpu {best['cpu']:7.2f} s  "
                      f"peak {best['peak_gib']:.2f} GiB  (best of {args.repeat}; load {args.load})", flush=True)
            d, p = results[(name, "default")], results[(name, "PASSIVE")]
            print(f"{name:6s} default / passive: wall {d['wall'] / p['wall']:.2f}x  cpu {d['cpu'] / p['cpu']:.2f}x", flush=True)
        print(json.dumps({f"{k[0]}/{k[1]}": v for k, v in results.items()}))
    finally:
        for b in burners:
            b.terminate()


if __name__ == "__main__":
    main()
