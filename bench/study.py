"""The paper's whole evaluation as one study, in process (``cefsim study``'s runner):
3 robots × 5 accelerators × 3 modes = 45 campaigns, D1–D4.

    .venv/bin/python bench/study.py --preset paper            # paper scale (16,384 poses,
                                                              # 32,768 motions, 10,000 environments)
    .venv/bin/python bench/study.py --preset paper --quick    # 512 poses, 768 motions, 1,000 environments

Prints per campaign: wall and CPU seconds, peak RSS of this process so far, the cost
model's predicted CPU seconds beside the measured; then totals, the paper's reported time
for the same work (~300,000 CPU hours, mostly exhaustive FI) and the study's ``paper``
table. The machine is shared: ``os.getloadavg()`` is printed beside the timings.
Memory: since the sharded data path every paper-scale campaign fits 4 GiB per process
(PUMA 761 × A1 cef-aware through one worker peaked at 3.79 GiB, 2026-12-15); before it,
PUMA × A1 exhaustive peaked at 6.9 GiB at 1,024 poses / 2,048 motions, which is why
``--quick`` is 768 motions. Time: the cost model prices the whole preset at ~110,000 CPU s
at 10,000 environments and ~27,000 CPU s even at 100 (motion sets, Phase 1 and reports
of 45 paper-scale campaigns), i.e. hours on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

# Paper §6.1.1: exhaustive FI 24,000 / 18,000 / 22,000 / 20,000 CPU hours for A1–A4 (per
# robot, as we read it), Phase 1 1–2 h and Phase 2 < 2 h per accelerator: about
# 3 × 84,000 h exhaustive + CEF-aware and uniform ≈ 250,000–300,000 CPU hours.
PAPER_CPU_HOURS = 300_000
QUICK = {"poses": 512, "motions": 768, "environments": 1000}


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def study_spec(args) -> dict:
    base: dict = {}
    poses = args.poses or (QUICK["poses"] if args.quick else None)
    motions = args.motions or (QUICK["motions"] if args.quick else None)
    envs = args.environments or (QUICK["environments"] if args.quick else None)
    if poses or motions:
        base["motion_set"] = {k: v for k, v in (("poses", poses), ("motions", motions)) if v}
    if envs:
        base["environments"] = {"count": envs}
    spec = {"name": "paper" + (" (quick)" if args.quick else ""), "preset": args.preset, "base": base}
    if args.robots:
        spec["axes"] = {"robot": args.robots}
    return spec


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper", choices=["paper"])
    parser.add_argument("--quick", action="store_true", help=f"scale {QUICK}")
    parser.add_argument("--poses", type=int)
    parser.add_argument("--motions", type=int)
    parser.add_argument("--environments", type=int)
    parser.add_argument("--robots", nargs="+", help="restrict the robot axis")
    parser.add_argument("--out", help="study folder (default: a temporary one)")
    parser.add_argument("--cache", help="artifact cache (default: a fresh temporary one, nothing reused)")
    args = parser.parse_args()

    from cefsim.store import ArtifactStore
    from cefsim.study import estimate_campaign, expand_study
    from cefsim.local_executor import run_study

    spec = study_spec(args)
    study = expand_study(spec)
    print(f"study {json.dumps(spec)}: {len(study.campaigns)} campaigns, load {os.getloadavg()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or Path(tmp) / "study")
        store = ArtifactStore(args.cache or Path(tmp) / "cache")
        t0, c0 = time.perf_counter(), time.process_time()
        last = [t0, c0]
        rows = []

        def on_campaign(c, report) -> None:
            now, cpu = time.perf_counter(), time.process_time()
            wall, used = now - last[0], cpu - last[1]
            last[:] = [now, cpu]
            predicted = estimate_campaign(c.spec)
            rows.append((c, wall, used, predicted.cpu_seconds))
            print(f"{len(rows):>2}/{len(study.unique)} {c.spec.robot:>8} {c.spec.accelerator:>9} {c.spec.mode:>10}: "
                  f"wall {wall:8.1f} s  cpu {used:8.1f} s  predicted cpu {predicted.cpu_seconds:9.1f} s "
                  f"({predicted.model})  fault sites {report['fault_sites']:>12,}  peak RSS {peak_rss_mib():7.0f} MiB  "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)

        files = run_study(study, out, store=store, on_campaign=on_campaign)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        report = json.loads(files["report.json"])
        by_mode: dict[str, float] = {}
        for c, _, used, _ in rows:
            by_mode[c.spec.mode] = by_mode.get(c.spec.mode, 0.0) + used
        print(f"\ntotal: wall {wall:.1f} s ({wall / 60:.1f} min), CPU {cpu:.1f} s ({cpu / 3600:.3f} CPU h), "
              f"peak RSS {peak_rss_mib():.0f} MiB (one process: cefsim study in process), load {os.getloadavg()}")
        print("CPU by mode: " + ", ".join(f"{m} {s:.1f} s" for m, s in by_mode.items())
              + f"; report (figures) {cpu - sum(by_mode.values()):.1f} s")
        print(f"paper: ~{PAPER_CPU_HOURS:,} CPU hours for the same work (mostly exhaustive FI) → "
              f"{PAPER_CPU_HOURS * 3600 / max(cpu, 1e-9):,.0f}× our CPU time at this scale")
        print(f"study bundle: {', '.join(f'{n} {len(b):,} B' for n, b in files.items())} in {out}")
        print("\npaper table (id | paper | measured | how | reading):")
        for row in report["paper"]:
            m = row["measured"]
            print(f"- {row['id']} | {row['paper']} | {m if not isinstance(m, float) else f'{m:.4g}'} | "
                  f"{row['how']} | {row['reading']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
