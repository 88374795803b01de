"""Numbers a reader can set beside the paper's (issue 11): jaco2, A1, A2, A3_scaled, A4, D1–D4.

Per accelerator one exhaustive, one cef-aware and one uniform campaign (the relative
2.5 % margin of the paper, SPEC §6) run in process with ``cefsim.local_executor.run_campaign``
(Phase 1 computed once per accelerator and shared by its three campaigns; motion set and
environments from the artifact cache). Prints, each beside the paper's figure:

* FI runs, speedup over exhaustive with and without Phase 1, the margin met or not, the
  measured error |p − p_exhaustive| / p_exhaustive per density, and the geometric means
  (paper §6.1: 23,000× at 2.5 % error; Table 2: 10¹⁰ exhaustive, ~7·10⁶ uniform and
  cef-aware Phase 2 runs, 10⁶ Phase 1);
* the speedup-vs-error curve (paper Fig. "Error versus speedup"): an M sweep — Phase-2
  runs capped at ``max_fi_runs = M`` (a relative margin too small to be met, so the cap
  decides) for M = exhaustive / s, s in ``--sweep`` (uniform: those under its cap, and the
  absolute ``--uniform-sweep`` M), on ``--sweep-density``;
* "cef over X" from the exhaustive campaigns' curves (the paper's curves are exhaustive FI
  based) at fixed f and as the paper's geometric mean, per accelerator and pooled as the
  paper pools (``cefsim.analysis.compare``), beside §1/§6.2's figures;
* CEF shares (paper §6.1.2: A1 20 % and A4 99 % CEF 0, A2 20 % CEF > 6, A3 15 % CEF > 10);
* wall/CPU time per campaign, peak RSS, load.

    PYTHONPATH=$PWD .venv/bin/python bench/fidelity.py --poses 256 --motions 512 --environments 200
    PYTHONPATH=$PWD .venv/bin/python bench/fidelity.py --cache /tmp/fidelity-cache   # paper scale

Reports are cached by spec digest under ``<cache>/fidelity/`` so a rerun (or a run cut
short) skips finished campaigns; the figure goes to ``--out`` (HTML with an SVG plot).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ACCELERATORS = ("A1", "A2", "A3_scaled", "A4")
DENSITIES = ("D1", "D2", "D3", "D4")
MODES = ("exhaustive", "cef-aware", "uniform")
PAPER_SPEEDUP = 23_000  # §6.1: cef-aware, geometric mean, 2.5 % error
PAPER_RUNS = {"exhaustive": 1e10, "uniform": 7e6, "cef-aware": 7e6, "phase1": 1e6}  # Table 2
PAPER_M = {"A1": 2e6, "A2": 2e5, "A3": 15e3, "A4": 2e6}  # §5.3 (A3: unscaled)
# §6.1.2 CEF shares: (report key, paper share)
PAPER_SHARES = {"A1": ("fraction_cef_0", 0.20), "A2": ("fraction_cef_gt_6", 0.20),
                "A3_scaled": ("fraction_cef_gt_10", 0.15), "A4": ("fraction_cef_0", 0.99)}
# §6.2 per accelerator, other than the pooled ones of compare.PAPER_PER_ACCELERATOR
PAPER_EXTRA = {("A1", "cs_volume"): 52.35, ("A2", "cs_volume"): 1.25, ("A2", "box_volume"): 2.10,
               ("A3_scaled", "cs_volume"): 1.07, ("A4", "cs_volume"): 1.02,
               ("A1", "ideal"): 1 / 1.60, ("A2", "ideal"): 1 / 1.66, ("A3_scaled", "ideal"): 0.79,
               ("A4", "ideal"): 0.83}


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def geomean(values) -> float | None:
    v = [float(x) for x in values if x is not None and math.isfinite(x) and x > 0]
    return math.exp(sum(map(math.log, v)) / len(v)) if v else None


def fmt(x, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, int) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e6):
        return f"{int(x):,}"
    return f"{x:.{digits}g}"


def base_spec(args, accelerator: str) -> dict:
    return {
        "robot": "jaco2",
        "accelerator": accelerator,
        "motion_set": {"poses": args.poses, "motions": args.motions, "grid": args.grid},
        "environments": {"count": args.environments, "densities": list(args.densities)},
        "error_margin": args.error_margin,
        "margin": "relative",
        "max_rounds": args.max_rounds,
    }


class Runner:
    """Runs campaigns in process, Phase 1 shared per accelerator, reports cached by digest."""

    def __init__(self, cache: Path, n_shards: int | None, cached_only: bool = False):
        from cefsim.store import ArtifactStore

        self.store = ArtifactStore(cache)
        self.reports = cache / "fidelity"
        self.reports.mkdir(parents=True, exist_ok=True)
        self.previous = None
        self.n_shards = n_shards
        self.cached_only = cached_only
        self.timings: list[tuple[str, float, float]] = []

    def run(self, spec_dict: dict, label: str) -> dict | None:
        from cefsim.campaign import report_json_bytes
        from cefsim.local_executor import run_campaign
        from cefsim.spec import parse_spec

        spec = parse_spec(spec_dict)
        path = self.reports / f"{spec.digest()}.json"
        if path.exists():
            print(f"  {label}: cached ({path.name})", flush=True)
            return json.loads(path.read_bytes())
        if self.cached_only:
            print(f"  {label}: not cached, skipped (--cached-only)", flush=True)
            return None
        t0, c0 = time.perf_counter(), time.process_time()
        report, self.previous = run_campaign(spec, None, store=self.store, n_shards=self.n_shards,
                                             reuse=self.previous)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        path.write_bytes(report_json_bytes(report))
        self.timings.append((label, wall, cpu))
        print(f"  {label}: wall {wall:8.1f} s  cpu {cpu:8.1f} s  fault sites {report['fault_sites']:>12,}  "
              f"peak RSS {peak_rss_mib():7.0f} MiB  load {os.getloadavg()[0]:.1f}", flush=True)
        return report


def runs_of(report: dict, label: str) -> dict:
    d = report["densities"][label]
    phase2 = int(d["fi_runs"])
    phase1 = int(d.get("fi_runs_phase1") or 0)
    exhaustive = int(d.get("fi_runs_exhaustive") or report["fault_sites"] * d["environments"])
    return {"phase2": phase2, "phase1": phase1, "exhaustive": exhaustive,
            "speedup": exhaustive / (phase1 + phase2) if phase1 + phase2 else None,
            "speedup_phase2": exhaustive / phase2 if phase2 else None}


def rel_error(estimate: float, exact: float) -> float | None:
    return abs(estimate - exact) / exact if exact > 0 else None


def sampled_table(reports: dict, densities) -> dict:
    """Rows of the 2.5 % campaigns; returns the per-mode geometric means."""
    print(f"\n== Sampled FI at relative {reports['_e']:.1%} vs exhaustive (paper §6.1: cef-aware "
          f"{PAPER_SPEEDUP:,}x geomean at 2.5 % error; Table 2: exhaustive 1e10, uniform 7e6, "
          f"cef-aware Phase 1 1e6 + Phase 2 7e6 runs)")
    print(f"{'acc':9} {'mode':9} {'dens':4} {'rounds':>6} {'met':>5} {'phase2 runs':>12} {'phase1':>10} "
          f"{'exhaustive':>14} {'speedup':>9} {'ph2-only':>9} {'p exact':>10} {'p est':>10} {'error':>7}")
    means: dict[str, dict[str, list]] = {}
    for acc in ACCELERATORS:
        if acc not in reports:
            continue
        ex = reports[acc]["exhaustive"]
        for mode in ("cef-aware", "uniform"):
            r = reports[acc][mode]
            for label in densities:
                d, runs = r["densities"][label], runs_of(r, label)
                exact = ex["densities"][label]["p_sdc"]["estimate"]
                err = rel_error(d["p_sdc"]["estimate"], exact)
                m = d.get("margin", {})
                print(f"{acc:9} {mode:9} {label:4} {m.get('rounds', 1):>6} {str(m.get('met', '-')):>5} "
                      f"{runs['phase2']:>12,} {runs['phase1']:>10,} {runs['exhaustive']:>14,} "
                      f"{fmt(runs['speedup']):>9} {fmt(runs['speedup_phase2']):>9} {exact:>10.3e} "
                      f"{d['p_sdc']['estimate']:>10.3e} {fmt(err):>7}")
                agg = means.setdefault(mode, {"speedup": [], "speedup_phase2": [], "error": []})
                agg["speedup"].append(runs["speedup"])
                agg["speedup_phase2"].append(runs["speedup_phase2"])
                agg["error"].append(err)
    for mode, agg in means.items():
        errs = [e for e in agg["error"] if e is not None]
        print(f"geomean {mode:9}: speedup {fmt(geomean(agg['speedup']))}x (Phase 2 only "
              f"{fmt(geomean(agg['speedup_phase2']))}x), measured error max {fmt(max(errs) if errs else None)} "
              f"median {fmt(sorted(errs)[len(errs) // 2] if errs else None)}; paper: "
              + (f"{PAPER_SPEEDUP:,}x at 2.5 %" if mode == "cef-aware" else "similar to cef-aware"))
    return means


def sweep_accelerator(runner: Runner, args, acc: str, ex: dict | None) -> list[dict]:
    """The M sweep of one accelerator on one density: (mode, M, speedup, measured error).
    Uniform points above ``--uniform-max-fi-runs`` are skipped (the pair engine's cost)."""
    points = []
    label = args.sweep_density
    if ex is None:
        return points
    exact = ex["densities"][label]["p_sdc"]["estimate"]
    total = int(ex["fault_sites"]) * int(ex["densities"][label]["environments"])
    for mode in ("cef-aware", "uniform"):
        ms = [max(1, int(total / s)) for s in args.sweep]
        if mode == "uniform":  # the pair engine's cost: absolute M at and below the cap
            ms = [m for m in ms if m <= args.uniform_max_fi_runs] + [int(m) for m in args.uniform_sweep]
        for m in sorted(set(ms)):
            spec = base_spec(args, acc) | {"mode": mode, "max_fi_runs": m, "error_margin": args.sweep_margin,
                                           "max_rounds": 100}
            spec["environments"] = dict(spec["environments"], densities=[label])
            r = runner.run(spec, f"{acc} {mode} M={m:,}")
            if r is None:
                continue
            runs = runs_of(r, label)
            est = r["densities"][label]["p_sdc"]["estimate"]
            points.append({"accelerator": acc, "mode": mode, "M": m, "speedup": runs["speedup"],
                           "speedup_phase2": runs["speedup_phase2"], "error": rel_error(est, exact),
                           "fi_runs": runs["phase2"]})
    return points


def sweep_table(points: list[dict], args) -> None:
    print(f"\n== M sweep on {args.sweep_density} (max_fi_runs = M, relative margin {args.sweep_margin:g} so the cap "
          f"decides; paper Fig. 'Error versus speedup': cef-aware {PAPER_SPEEDUP:,}x below 2.5 % error, uniform similar)")
    print(f"{'acc':9} {'mode':9} {'M':>12} {'phase2 runs':>12} {'speedup':>9} {'ph2-only':>9} {'error':>8}")
    for p in points:
        print(f"{p['accelerator']:9} {p['mode']:9} {p['M']:>12,} {p['fi_runs']:>12,} {fmt(p['speedup']):>9} "
              f"{fmt(p['speedup_phase2']):>9} {fmt(p['error']):>8}")
    return points


def heuristics_table(reports: dict, densities) -> None:
    from cefsim.analysis.compare import (
        FIXED_FRACTIONS, PAPER_PER_ACCELERATOR, PAPER_POOLED, compare_curves, per_accelerator, pool,
    )

    print("\n== 'cef over X' on the exhaustive campaigns' curves (ratio of FIT reductions at the same protected "
          "fraction; mean = geometric mean over f = 0.01..0.99 with its finite points; zero = f where FIT left is 0)")
    print(f"{'acc':9} {'X':16} {'dens':4} " + " ".join(f"{'f=' + format(f, 'g'):>8}" for f in FIXED_FRACTIONS)
          + f" {'mean':>8} {'pts':>4} {'zero cef':>8} {'zero X':>8}")
    rows = []
    for acc in ACCELERATORS:
        if acc not in reports:
            continue
        r = reports[acc]["exhaustive"]
        for label in densities:
            curves = r["densities"][label]["mitigation"]["curves"]
            for other in sorted(curves):
                if other == "cef":
                    continue
                c = compare_curves(curves["cef"], curves[other])
                rows.append((acc, other, c["mean"]))
                print(f"{acc:9} {other:16} {label:4} " + " ".join(f"{fmt(v):>8}" for v in c["at"].values())
                      + f" {fmt(c['mean']):>8} {c['points']:>4} {fmt(c['zero_at']['cef']):>8} "
                        f"{fmt(c['zero_at']['other']):>8}")
    per_acc = per_accelerator(rows)
    print("\nper accelerator (geometric mean over densities) | paper §6.2")
    for other, accs in sorted(per_acc.items()):
        for acc, value in accs.items():
            paper = PAPER_PER_ACCELERATOR.get(other, {}).get(acc, PAPER_EXTRA.get((acc, other)))
            print(f"  cef over {other:16} {acc:9}: {fmt(value):>8} | paper {fmt(paper)}")
    pooled = pool(per_acc)
    print("pooled as the paper pools (geometric mean across its accelerators) | paper §1")
    for other, p in pooled.items():
        print(f"  cef over {other:16}: {fmt(p['value']):>8} over {', '.join(p['accelerators'])}"
              f"{' (missing ' + ', '.join(p['missing']) + ')' if p['missing'] else ''} | paper {PAPER_POOLED[other]}x")


def shares_table(reports: dict) -> None:
    print("\n== CEF shares (Phase 1) | paper §6.1.2")
    for acc in ACCELERATORS:
        if acc not in reports:
            continue
        dist = reports[acc]["exhaustive"]["cef_distribution"]
        key, paper = PAPER_SHARES[acc]
        extra = ""
        if "entry_shares" in dist:
            extra = f"; entry shares {json.dumps(dist['entry_shares'])}"
        print(f"  {acc:9} {key}: {dist[key]:.4f} | paper {paper:.2f}  (CEF 0 {dist['fraction_cef_0']:.4f}, "
              f"> 6 {dist['fraction_cef_gt_6']:.4f}, > 10 {dist['fraction_cef_gt_10']:.4f}, max {dist['max']}){extra}")


def write_figure(points: list[dict], means: dict, args, out: Path) -> None:
    """Speedup (log x) vs measured error (%), one series per accelerator × mode, the 2.5 %
    line and the paper's 23,000× marked, as an HTML page with an SVG plot."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    series: dict[tuple, list] = {}
    for p in points:  # errors floored at 0.01 % for the log axis
        if p["error"] is not None and p["speedup"]:
            err = max(100 * p["error"], 0.01)
            series.setdefault((p["accelerator"], p["mode"]), []).append((p["speedup"], err))
            if p["mode"] == "cef-aware":
                series.setdefault((p["accelerator"], "cef-aware, Phase 2 only"), []).append((p["speedup_phase2"], err))
    for (acc, mode), xy in sorted(series.items()):
        xy.sort()
        style = {"cef-aware": ("o", "-", "full"), "uniform": ("s", "--", "full")}.get(mode, ("o", ":", "none"))
        ax.plot([x for x, _ in xy], [y for _, y in xy], marker=style[0], linestyle=style[1], fillstyle=style[2],
                label=f"{acc} {mode}")
    ax.axhline(2.5, color="grey", linewidth=0.8)
    ax.axvline(PAPER_SPEEDUP, color="red", linewidth=0.8, label="paper 23,000x")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("speedup over exhaustive FI (FI runs, Phase 1 charged)")
    ax.set_ylabel("error of P(SDC-C) vs exhaustive (%)")
    ax.set_title(f"jaco2 {args.sweep_density}: error versus speedup (M sweep)")
    ax.legend(fontsize=7, ncol=2)
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    fig.savefig(out.with_suffix(".png"), dpi=110, bbox_inches="tight")
    plt.close(fig)
    rows = "".join(f"<tr><td>{p['accelerator']}</td><td>{p['mode']}</td><td>{p['M']:,}</td><td>{fmt(p['speedup'])}"
                   f"</td><td>{fmt(p['speedup_phase2'])}</td><td>{fmt(p['error'])}</td></tr>" for p in points)
    out.write_text(f"<html><body><h1>bench/fidelity.py</h1><p>{json.dumps(vars(args))}</p>{buf.getvalue()}"
                   f"<table border=1><tr><th>acc</th><th>mode</th><th>M</th><th>speedup</th><th>Phase 2 only</th>"
                   f"<th>error</th></tr>{rows}</table></body></html>")
    print(f"\nfigure: {out} and {out.with_suffix('.png')}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--poses", type=int, default=16_384)
    parser.add_argument("--motions", type=int, default=32_768)
    parser.add_argument("--grid", type=int, default=32)
    parser.add_argument("--environments", type=int, default=10_000)
    parser.add_argument("--densities", nargs="+", default=list(DENSITIES))
    parser.add_argument("--accelerators", nargs="+", default=list(ACCELERATORS), choices=ACCELERATORS)
    parser.add_argument("--error-margin", type=float, default=0.025)
    parser.add_argument("--max-rounds", type=int, default=20)
    parser.add_argument("--sweep", type=float, nargs="*", default=[1e5, 1e4, 1e3, 1e2],
                        help="M sweep: speedups s, M = exhaustive runs / s (none: no sweep)")
    parser.add_argument("--sweep-density", default="D1")
    parser.add_argument("--sweep-margin", type=float, default=0.001)
    parser.add_argument("--uniform-max-fi-runs", type=int, default=10_000_000,
                        help="uniform Phase-2 cap (the pair engine runs ~1e5 pairs/s; paper Table 2: 7e6)")
    parser.add_argument("--uniform-sweep", type=float, nargs="*", default=[1e5, 1e6, 1e7],
                        help="uniform M sweep points (absolute Phase-2 runs), besides --sweep points under the cap")
    parser.add_argument("--cached-only", action="store_true", help="print from cached reports, run nothing")
    parser.add_argument("--shards", type=int)
    parser.add_argument("--cache", help="artifact + report cache (default: a temporary one)")
    parser.add_argument("--out", default="/tmp/fidelity.html", help="figure (HTML with SVG)")
    args = parser.parse_args()
    print(f"bench/fidelity.py {json.dumps(vars(args))}; load {os.getloadavg()}", flush=True)
    t0, c0 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(Path(args.cache or tmp), args.shards, args.cached_only)
        reports: dict = {"_e": args.error_margin}
        points: list[dict] = []
        for acc in args.accelerators:
            print(f"{acc}:", flush=True)
            got = {}
            for mode in MODES:
                spec = base_spec(args, acc) | {"mode": mode}
                if mode == "uniform":
                    spec["max_fi_runs"] = args.uniform_max_fi_runs
                got[mode] = runner.run(spec, f"{acc} {mode}")
            if all(v is not None for v in got.values()):
                reports[acc] = got
            if args.sweep:  # right after its campaigns: Phase 1 is shared with them
                points += sweep_accelerator(runner, args, acc, got["exhaustive"])
        reports_only = {k: v for k, v in reports.items() if k != "_e"}
        shares_table(reports_only)
        means = sampled_table(reports, args.densities)
        heuristics_table(reports_only, args.densities)
        if points:
            sweep_table(points, args)
            write_figure(points, means, args, Path(args.out))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"\ntotal: wall {wall:.1f} s, CPU {cpu:.1f} s, peak RSS {peak_rss_mib():.0f} MiB, load {os.getloadavg()}")
    for label, w, c in runner.timings:
        print(f"  {label}: wall {w:.1f} s cpu {c:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
