"""Phase 1 at paper scale: wall time, peak memory, bits/s and fast/golden speedup.

    .venv/bin/python bench/phase1.py [--motion-set FILE] [--synthetic] [--golden-bits N]

Motion set: ``--motion-set`` (a SPEC §11 motion_set.npz), else jaco2 with 16,384 poses,
32,768 motions, G = 32, seed 1 from ``cefsim.motion_set.generate_motion_set``, else (or
with ``--synthetic``) 32,768 synthetic capsule-chain swept spaces. Each accelerator runs
in its own process so that its peak RSS is its own (motion set and image included).

Speedup per FI run = golden seconds per bit (measured on ``--golden-bits`` uniformly
random bits) / fast seconds per bit (Phase 1 wall time over all fault sites, numba
compilation excluded; "cpu s" is the process CPU time of that run, all threads, which
shows how much of the wall time other load on the machine took). The "simulated" column divides only by the bits the fast engine
actually computes (the rest are provably effect-free: unused A3 entries, A4 empty voxels).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cefsim.accelerators import ACCELERATORS
from cefsim.synthetic import synthetic_motion_set

PAPER = {  # SPEC §9 reference CEF distributions
    "A1": "20% of bits CEF 0",
    "A2": "20% of bits CEF > 6",
    "A3": "15% of bits CEF > 10",
    "A3_scaled": "15% of bits CEF > 10",
    "A4": "> 99% of bits CEF 0",
}


def load_motion_set(path: str):
    with np.load(path, allow_pickle=False) as f:
        return SimpleNamespace(
            grid=int(f["grid"]),
            reach_m=float(f["reach_m"]),
            swept_indptr=f["swept_indptr"].astype(np.int64),
            swept_voxels=f["swept_voxels"].astype(np.int32),
            n_motions=f["swept_indptr"].size - 1,
        )


def worker(name: str, path: str, golden_bits: int) -> dict:
    """Benchmark one accelerator; returns a JSON-ready dict."""
    from cefsim.accelerators import encode_image, get_accelerator, motion_slice
    from cefsim.phase1 import cef_fractions, fault_effects, golden_fault_effect, run_phase1

    ms = load_motion_set(path)
    t = time.perf_counter()
    image = encode_image(name, ms)
    encode_s = time.perf_counter() - t
    t = time.perf_counter()
    run_phase1(image, ms, 0, 1)  # numba compilation / cache load
    fault_effects(image, ms, [0])
    warm_s = time.perf_counter() - t
    t, cpu = time.perf_counter(), time.process_time()
    phase1 = run_phase1(image, ms)
    phase1_s, phase1_cpu_s = time.perf_counter() - t, time.process_time() - cpu
    acc = get_accelerator(name)
    part = motion_slice(image, ms, 0, image.n_motions)
    simulated = acc.candidate_sites(part, acc.fault_context(part)).size
    rows = phase1.site[np.random.default_rng(1).choice(phase1.site.size, min(10**6, phase1.site.size), replace=False)]
    t = time.perf_counter()
    effects = fault_effects(image, ms, rows)
    effects_s = time.perf_counter() - t
    sites = np.random.default_rng(2).choice(image.fault_sites, golden_bits, replace=False)
    motion, address, bit = image.locate(sites)
    t = time.perf_counter()
    for m, a, b in zip(motion.tolist(), address.tolist(), bit.tolist()):
        golden_fault_effect(image, ms, m, a, b)
    golden_per_bit = (time.perf_counter() - t) / golden_bits
    fast_per_bit = phase1_s / image.fault_sites
    return {
        "accelerator": name,
        "fault_sites": image.fault_sites,
        "simulated_bits": int(simulated),
        "rows": int(phase1.site.size),
        "encode_s": encode_s,
        "warmup_s": warm_s,
        "phase1_s": phase1_s,
        "phase1_cpu_s": phase1_cpu_s,
        "bits_per_s": image.fault_sites / phase1_s,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "golden_ms_per_bit": golden_per_bit * 1e3,
        "speedup": golden_per_bit / fast_per_bit,
        "speedup_simulated": golden_per_bit / (phase1_s / max(simulated, 1)),
        "fault_effects_sites": len(effects),
        "fault_effects_s": effects_s,
        "fractions": cef_fractions(phase1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion-set", help="SPEC §11 motion_set.npz")
    p.add_argument("--synthetic", action="store_true", help="use 32,768 synthetic motions")
    p.add_argument("--golden-bits", type=int, default=2000)
    p.add_argument("--accelerators", nargs="+", default=list(ACCELERATORS))
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.motion_set, args.golden_bits)))
        return

    tmp = tempfile.TemporaryDirectory()
    path = args.motion_set
    if path is None:
        path = str(Path(tmp.name) / "motion_set.npz")
        t = time.perf_counter()
        try:
            if args.synthetic:
                raise ImportError
            from cefsim.motion_set import generate_motion_set

            ms = generate_motion_set("jaco2", 16384, 32768, 32, 1)
            source = "jaco2, 16,384 poses, 32,768 motions, G = 32, seed 1"
            ms.save(path)
        except ImportError:
            ms = synthetic_motion_set(32768, 32, seed=1)
            source = "SYNTHETIC capsule chains, 32,768 motions, G = 32"
            np.savez(path, grid=ms.grid, reach_m=ms.reach_m, swept_indptr=ms.swept_indptr, swept_voxels=ms.swept_voxels)
        print(f"motion set: {source} ({time.perf_counter() - t:.1f} s)")
    ms = load_motion_set(path)
    sizes = np.diff(ms.swept_indptr)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other processes slow every column)")
    print(
        f"motions {ms.n_motions:,}, G = {ms.grid}, swept voxels {sizes.sum():,} "
        f"(per motion median {np.median(sizes):.0f}, p99 {np.percentile(sizes, 99):.0f}, max {sizes.max()})"
    )
    print(
        f"{'acc':9} {'fault sites':>14} {'rows':>11} {'encode s':>8} {'phase1 s':>8} {'cpu s':>6} {'Mbit/s':>8} {'peak MiB':>8} "
        f"{'golden ms':>9} {'speedup':>10} {'(simul.)':>9} {'effects/s':>10}  CEF 0 / >6 / >10      paper"
    )
    for name in args.accelerators:
        cmd = [sys.executable, __file__, "--worker", name, "--motion-set", path, "--golden-bits", str(args.golden_bits)]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            print(f"{name:9} failed: {run.stderr.strip().splitlines()[-1]}")
            continue
        r = json.loads(run.stdout)
        f = r["fractions"]
        print(
            f"{name:9} {r['fault_sites']:>14,} {r['rows']:>11,} {r['encode_s']:>8.1f} {r['phase1_s']:>8.2f} {r['phase1_cpu_s']:>6.1f} "
            f"{r['bits_per_s'] / 1e6:>8.1f} {r['peak_rss_mib']:>8.0f} {r['golden_ms_per_bit']:>9.3f} "
            f"{r['speedup']:>9.0f}x {r['speedup_simulated']:>8.0f}x {r['fault_effects_sites'] / r['fault_effects_s']:>10.2e}  "
            f"{f['cef_0']:6.1%} {f['cef_gt_6']:6.1%} {f['cef_gt_10']:6.1%}   {PAPER[name]}"
        )


if __name__ == "__main__":
    main()
