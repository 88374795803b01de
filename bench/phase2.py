"""Paper-scale Phase-2 benchmark (SPEC §9): modes, intervals, speedups and mitigation.

    .venv/bin/python bench/phase2.py [--accelerators A1 A2 ...] [--densities D1 D2 D3 D4]
                                     [--count 10000] [--cache /tmp/cefsim-bench]

Builds (or loads from ``--cache``) the jaco2 motion set (16,384 poses, 32,768 motions,
G = 32) and the density environment sets, then per accelerator runs Phase 1 and, per
density, exhaustive, cef-aware (95 %, 2.5 %) and uniform Phase 2, and prints:

* time of each mode and the peak resident memory of the process;
* Spearman correlation between CEF and per-bit exhaustive P(SDC-C) over all bits (ties
  averaged; the ~10⁹ zero bits of A4 enter as one weighted point);
* cef-aware relative error vs exhaustive, whether the interval holds the exact value, and
  its FI-run reduction (exhaustive runs / cef-aware runs);
* FIT-reduction ratio of ``cef`` over ``uniform``, ``bit_position``, ``access_frequency``
  and ``ideal`` (exhaustive): geometric mean over the curve points 0 < f < 1 at which
  both reductions are finite of ``reduction_cef(f) / reduction_other(f)``, all curves
  evaluated with the exhaustive per-bit P(SDC-C); ``cef`` ranks by Phase-1 CEF only.

Each figure is printed beside the paper's (SPEC §9) for comparison, not for tuning.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from cefsim.accelerators import encode_image, get_accelerator
from cefsim.analysis import (
    bit_probabilities,
    estimate,
    fit_per_probability,
    fit_reduction_curve,
    group_estimates,
    make_ordering,
    plan_phase2,
    protection_profile,
    run_phase2_shard,
)
from cefsim.environments import EnvironmentSet, generate_environments
from cefsim.motion_set import MotionSet, generate_motion_set
from cefsim.phase1 import Phase1Result, access_counts, run_phase1

PAPER = {
    "speedup_geomean": 23_000,
    "ratio": {"uniform": 12.3, "bit_position": 9.6, "access_frequency": 4.2},
    "cef_zero": {"A1": "20 % of bits CEF 0", "A4": "> 99 % CEF 0"},
}
COMPARED = ("uniform", "bit_position", "access_frequency", "ideal")


def peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def load_phase1(path: Path) -> Phase1Result:
    """``Phase1Result.from_bytes`` without its transient copies (file bytes + astype):
    A1's ~10⁸ rows would otherwise triple the peak memory."""
    with np.load(path, allow_pickle=False) as a:
        return Phase1Result(
            accelerator=str(a["accelerator"]), word_bits=int(a["word_bits"]), fault_sites=int(a["fault_sites"]),
            motions=tuple(int(m) for m in a["motions"]), site=a["site"].astype(np.int64, copy=False),
            cef=a["cef"].astype(np.int32, copy=False), cs_volume=a["cs_volume"].astype(np.int32, copy=False),
        )


def cached(path: Path, build, load, save):
    if path.exists():
        return load(path)
    obj = build()
    save(obj, path)
    return obj


def spearman_cef_p(phase1, counts, chunk: int = 1 << 23) -> float:
    """Spearman ρ of CEF and per-bit exhaustive P(SDC-C) over all fault sites, ties
    averaged.

    ``P = sdc / E`` ranks as the integer ``sdc``, and CEF is a small integer too, so ρ
    comes from their joint histogram (built in chunks: A1 has ~10⁸ rows) without
    sorting. Sites without a Phase-1 row have CEF 0 and P = 0; they enter as one point
    of weight ``fault_sites − rows``.
    """
    rows = np.asarray(phase1.site)
    cef = np.asarray(phase1.cef)
    if counts.site.size == rows.size and np.array_equal(counts.site, rows):
        sdc = counts.sdc  # exhaustive: one count per Phase-1 row
    else:
        sdc = np.zeros(rows.size, dtype=np.int64)
        sdc[np.searchsorted(rows, counts.site)] = counts.sdc
    present = np.zeros(int(cef.max(initial=0)) + 1, dtype=bool)
    for a in range(0, cef.size, chunk):
        present[np.unique(cef[a:a + chunk])] = True
    cef_values = np.flatnonzero(present)
    if cef_values[0] != 0:
        cef_values = np.concatenate([[0], cef_values])
    lut = np.zeros(int(cef_values[-1]) + 1, dtype=np.int64)
    lut[cef_values] = np.arange(cef_values.size)
    ny = int(sdc.max(initial=0)) + 1
    joint = np.zeros(cef_values.size * ny)
    for a in range(0, rows.size, chunk):
        key = lut[cef[a:a + chunk]] * ny + sdc[a:a + chunk]
        joint += np.bincount(key, minlength=joint.size)
    joint[0] += float(phase1.fault_sites - rows.size)
    joint = joint.reshape(cef_values.size, ny)
    ranks = lambda per: np.concatenate([[0.0], np.cumsum(per)[:-1]]) + (per + 1) / 2
    px, py = joint.sum(axis=1), joint.sum(axis=0)
    rx, ry = ranks(px), ranks(py)  # absent values have zero weight: their rank is unused
    n = joint.sum()
    dx, dy = rx - (px @ rx) / n, ry - (py @ ry) / n
    cov = dx @ joint @ dy
    return float(cov / np.sqrt((px @ dx**2) * (py @ dy**2)))


def geomean_ratio(cef_curve: dict, other_curve: dict) -> float | None:
    f = np.array(cef_curve["fraction"])
    a = np.array([np.nan if r is None else r for r in cef_curve["reduction"]], dtype=float)
    b = np.array([np.nan if r is None else r for r in other_curve["reduction"]], dtype=float)
    ok = (f > 0) & (f < 1) & np.isfinite(a) & np.isfinite(b)
    return float(np.exp(np.mean(np.log(a[ok] / b[ok])))) if ok.any() else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--accelerators", nargs="+", default=["A1", "A2", "A3", "A3_scaled", "A4"])
    ap.add_argument("--densities", nargs="+", default=["D1", "D2", "D3", "D4"])
    ap.add_argument("--count", type=int, default=10_000)
    ap.add_argument("--poses", type=int, default=16_384)
    ap.add_argument("--motions", type=int, default=32_768)
    ap.add_argument("--grid", type=int, default=32)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/cefsim-bench"))
    ap.add_argument("--no-exhaustive", nargs="*", default=[], metavar="ACC",
                    help="accelerators to measure without the exhaustive reference (no error, ρ or ratios)")
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    robot, seed = "jaco2", 3

    t = time.perf_counter()
    ms = cached(
        args.cache / f"ms-{robot}-{args.poses}-{args.motions}-{args.grid}.npz",
        lambda: generate_motion_set(robot, args.poses, args.motions, args.grid, 1),
        MotionSet.load, lambda o, p: o.save(p),
    )
    print(f"motion set: {ms.n_motions} motions, {int(ms.swept_indptr[-1])} swept voxels ({time.perf_counter() - t:.1f} s)")
    envs = {}
    for label in args.densities:
        t = time.perf_counter()
        envs[label] = cached(
            args.cache / f"env-{robot}-{args.grid}-{label}-{args.count}.npz",
            lambda: generate_environments(robot, args.grid, label, args.count, 2),
            EnvironmentSet.load, lambda o, p: o.save(p),
        )
        print(f"environments {label}: {envs[label].n_environments}, achieved {envs[label].density_percent:.2f} % "
              f"({time.perf_counter() - t:.1f} s)")

    speedups = []
    ratios = {name: [] for name in COMPARED}
    for name in args.accelerators:
        acc = get_accelerator(name)
        image = encode_image(name, ms)
        t = time.perf_counter()
        phase1 = cached(
            args.cache / f"phase1-{name}-{args.poses}-{args.motions}-{args.grid}.bin",
            lambda: run_phase1(image, ms), load_phase1,
            lambda o, p: p.write_bytes(o.to_bytes()),
        )
        access = access_counts(image, ms)
        cef, bits = phase1.cef_groups()
        zero = bits[cef == 0].sum() / phase1.fault_sites
        print(f"\n== {name}: {phase1.fault_sites:,} fault sites, {phase1.site.size:,} Phase-1 rows, "
              f"{cef.size} CEF groups, CEF 0: {zero:.1%} (paper: {PAPER['cef_zero'].get(name, '-')}), "
              f"CEF>6 {bits[cef > 6].sum() / phase1.fault_sites:.1%}, CEF>10 {bits[cef > 10].sum() / phase1.fault_sites:.1%} "
              f"(phase 1 + access {time.perf_counter() - t:.1f} s)")
        bits_cdm, reuse_n = acc.bits_cdm(image), acc.reuse_n
        scale = fit_per_probability(bits_cdm, phase1.fault_sites, 20.49, reuse_n)
        orderings = {h: make_ordering(h, phase1=phase1, image=image, seed=seed, fields=acc.fields(args.grid), access=access)
                     for h in ("cef", "uniform", "bit_position", "access_frequency")}
        for label in args.densities:
            env = envs[label]
            E = env.n_environments
            timing = {}
            results = {}
            if name in args.no_exhaustive:
                for mode in ("cef-aware", "uniform"):
                    t = time.perf_counter()
                    plan = plan_phase2(mode, phase1, image, E, seed=seed, label=label, confidence=0.95, error_margin=0.025)
                    d = estimate(plan, phase1, run_phase2_shard(plan, image, ms, env, phase1=phase1), bits_cdm=bits_cdm, fit_raw=20.49, reuse_n=reuse_n)
                    p = d["p_sdc"]
                    print(f"  {label} ({env.density_percent:.2f} %) {mode}: P={p['estimate']:.4g} CI [{p['ci_low']:.3g}, {p['ci_high']:.3g}] "
                          f"FIT={d['fit']['estimate']:.4g} SIL {d['sil']} (estimate: SIL {d['sil_estimate']}), FI runs {d['fi_runs']:,} → "
                          f"reduction {d['speedup']:.0f}× [{time.perf_counter() - t:.1f} s]; no exhaustive reference", flush=True)
                    if mode == "cef-aware":
                        speedups.append(d["speedup"])
                continue
            for mode in ("exhaustive", "cef-aware", "uniform"):
                t = time.perf_counter()
                plan = plan_phase2(mode, phase1, image, E, seed=seed, label=label, confidence=0.95, error_margin=0.025)
                counts = run_phase2_shard(plan, image, ms, env, phase1=phase1)
                timing[mode] = time.perf_counter() - t
                results[mode] = (plan, counts)
            ex_plan, ex_counts = results["exhaustive"]
            exact = estimate(ex_plan, phase1, ex_counts, bits_cdm=bits_cdm, fit_raw=20.49, reuse_n=reuse_n)
            p_exact = exact["p_sdc"]["estimate"]
            model = bit_probabilities(ex_plan, phase1, ex_counts, group_estimates(ex_plan, phase1, ex_counts))
            rho = spearman_cef_p(phase1, ex_counts)
            line = [f"  {label} ({env.density_percent:.2f} %): exhaustive P={p_exact:.4g} FIT={exact['fit']['estimate']:.4g} "
                    f"SIL {exact['sil']} [{timing['exhaustive']:.1f} s]; Spearman(CEF, P)={rho:.3f}"]
            for mode in ("cef-aware", "uniform"):
                plan, counts = results[mode]
                d = estimate(plan, phase1, counts, bits_cdm=bits_cdm, fit_raw=20.49, reuse_n=reuse_n, exact=p_exact)
                p = d["p_sdc"]
                inside = p["ci_low"] <= p_exact <= p["ci_high"]
                rel = d["exhaustive"]["rel_error"]
                line.append(f"    {mode}: P={p['estimate']:.4g} CI [{p['ci_low']:.3g}, {p['ci_high']:.3g}] "
                            f"{'holds' if inside else 'MISSES'} exact, rel. error {'-' if rel is None else f'{rel:.1%}'}, "
                            f"FI runs {d['fi_runs']:,} → reduction {d['speedup']:.0f}× [{timing[mode]:.1f} s]"
                            + (f" (paper: {PAPER['speedup_geomean']:,}× geo-mean at 2.5 %)" if mode == "cef-aware" else ""))
                if mode == "cef-aware":
                    speedups.append(d["speedup"])
            del results, ex_counts, counts  # A1: ~10⁸ exhaustive counts; the curves need only ``model``
            ideal = make_ordering("ideal", phase1=phase1, image=image, seed=seed, ideal=model)
            curves = {h: fit_reduction_curve(protection_profile(model, o, scale), o)
                      for h, o in {**orderings, "ideal": ideal}.items()}
            parts = []
            for other in COMPARED:
                r = geomean_ratio(curves["cef"], curves[other])
                if r is not None:
                    ratios[other].append(r)
                paper = PAPER["ratio"].get(other)
                parts.append(f"{other} {'-' if r is None else f'{r:.2f}×'}" + (f" (paper {paper}×)" if paper else ""))
            line.append("    FIT reduction of cef over: " + ", ".join(parts))
            line.append(f"    peak memory {peak_gib():.2f} GiB")
            print("\n".join(line), flush=True)
    gm = lambda xs: float(np.exp(np.mean(np.log(xs)))) if xs else float("nan")
    print(f"\nSUMMARY cef-aware FI-run reduction geo-mean {gm(speedups):,.0f}× (paper 23,000×); "
          + "; ".join(f"cef/{k} geo-mean {gm(v):.2f}×" for k, v in ratios.items())
          + f"; peak memory {peak_gib():.2f} GiB")


if __name__ == "__main__":
    main()
