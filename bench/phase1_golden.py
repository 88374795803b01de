"""Fast Phase 1 engine vs the golden path on EVERY bit of real motions (not a test: hours
at G = 64, where one golden call costs up to 2 s).

    .venv/bin/python bench/phase1_golden.py [--robots jaco2,puma761,al5d] [--grids 32,64]
        [--accelerators A1,...] [--which smallest,largest] [--max-seconds S] [--out FILE]

The motions are those of ``tests/cefsim/test_phase1_real.py``: of each robot's motion
set with 12 poses, 16 motions, seed 3, the one with the smallest and the one with the
largest swept space; A3 / A3_scaled at the address width the set's largest motion needs.
For each (robot, grid, accelerator, motion) every bit is flipped through
``golden_fault_effect`` (one call per bit) and compared with ``fault_effects`` (C_b, A_b,
CEF, CS volume) and with ``run_phase1``'s rows. ``--max-seconds`` stops a case early and
reports how many of its bits were checked (bits in address order, so a stopped case has
checked a prefix). One JSON line per case on stdout (and ``--out``), with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from cefsim.accelerators import ACCELERATORS, encode_image
from cefsim.accelerators.octree import _encode
from cefsim.grid import check_grid
from cefsim.motion_set import generate_motion_set
from cefsim.phase1 import fault_effects, golden_fault_effect, run_phase1

POSES, MOTIONS, SEED = 12, 16, 3  # as tests/cefsim/test_phase1_real.py


def address_bits_for(ms) -> int:
    nodes = _encode(ms.swept_voxels, ms.swept_indptr, check_grid(ms.grid), 1)[1]
    return max(8, int(nodes.max() - 1).bit_length())


def check_motion(image, ms, phase1, motion: int, max_seconds: float) -> dict:
    lo, hi = int(image.indptr[motion]) * image.word_bits, int(image.indptr[motion + 1]) * image.word_bits
    sites = np.arange(lo, hi)
    effects = fault_effects(image, ms, sites)
    has_row = np.isin(sites, phase1.site)
    row = np.searchsorted(phase1.site, sites)
    motion_of, address, bit = image.locate(sites)
    start, checked, mismatches = time.perf_counter(), 0, []
    for i in range(sites.size):
        if time.perf_counter() - start > max_seconds:
            break
        g = golden_fault_effect(image, ms, motion, int(address[i]), int(bit[i]))
        ok = (
            np.array_equal(effects.critical(i), g.critical)
            and np.array_equal(effects.added(i), g.added)
            and (int(effects.cef[i]), int(effects.cs_volume[i])) == (g.cef, g.cs_volume)
            and has_row[i] == (g.cef > 0 or g.cs_volume > 0)
            and (not has_row[i] or (phase1.cef[row[i]], phase1.cs_volume[row[i]]) == (g.cef, g.cs_volume))
        )
        if not ok:
            mismatches.append([int(address[i]), int(bit[i])])
        checked += 1
    return {"bits": int(sites.size), "checked": checked, "every_bit": checked == sites.size,
            "mismatches": mismatches[:20], "n_mismatches": len(mismatches),
            "seconds": round(time.perf_counter() - start, 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="jaco2,puma761,al5d")
    p.add_argument("--grids", default="32,64")
    p.add_argument("--accelerators", default=",".join(ACCELERATORS))
    p.add_argument("--which", default="smallest,largest")
    p.add_argument("--max-seconds", type=float, default=float("inf"), help="per case")
    p.add_argument("--out", help="append JSON lines here too")
    args = p.parse_args(argv)
    failed = False
    for grid in map(int, args.grids.split(",")):
        for robot in args.robots.split(","):
            ms = generate_motion_set(robot, POSES, MOTIONS, grid, SEED)
            sizes = np.diff(ms.swept_indptr)
            motions = {"smallest": int(sizes.argmin()), "largest": int(sizes.argmax())}
            for name in args.accelerators.split(","):
                a = address_bits_for(ms) if name in ("A3", "A3_scaled") else None
                image = encode_image(name, ms, address_bits=a)
                phase1 = run_phase1(image, ms)
                for which in args.which.split(","):
                    m = motions[which]
                    result = {"robot": robot, "grid": grid, "accelerator": name, "address_bits": a,
                              "motion": m, "which": which, "voxels": int(sizes[m]),
                              **check_motion(image, ms, phase1, m, args.max_seconds),
                              "loadavg": [round(x, 1) for x in os.getloadavg()]}
                    failed |= result["n_mismatches"] > 0
                    line = json.dumps(result)
                    print(line, flush=True)
                    if args.out:
                        with open(args.out, "a") as f:
                            f.write(line + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
