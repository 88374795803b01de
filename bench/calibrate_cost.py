"""Calibrate the cost model (SPEC §13): measure, fit, write ``cefsim/cost_model.json``.

    PYTHONPATH=$PWD .venv/bin/python bench/calibrate_cost.py [--quick] [--raw FILE] [--fit-only FILE]
    PYTHONPATH=$PWD .venv/bin/python bench/calibrate_cost.py --rescale-phase1 bench/out/scale-phase1.json
    PYTHONPATH=$PWD .venv/bin/python bench/calibrate_cost.py --rescale-phase2 bench/out/scale-service-jaco2.json

Two parts, both in this process (numba kernels compiled once, cache on disk):

1. Geometry: mean voxels per motion, A2 boxes and octree nodes per motion for jaco2,
   puma761 and al5d at 256, 2,048 and 16,384 poses (motions = 2 × poses, the paper's
   ratio) and G = 8 … 128, on an evenly strided subset of each roadmap's edges (the
   roadmap, poses and edges, is cheap; sweeping the subset is exact for those motions).
2. Campaigns: small and mid campaigns (three robots, several grids, A1–A4, the three
   modes), step by step through ``cefsim.campaign``: CPU seconds (process time, all
   threads), wall seconds and peak RSS of each step (a sampler thread reads
   /proc/self/statm every 5 ms), and the bytes each artifact would store.

``--rescale-phase1 SCALE.json``: the model's Phase-1 CPU terms of each accelerator times
the geometric mean of measured / predicted Phase-1 CPU over the paper-scale ``phase1``
runs of ``bench/scale.py --json`` files (the small campaigns fit the terms' shape; the
paper-scale runs set their level); nothing else changes.

``--rescale-sweep SCALE.json``: the same for each robot's motion-set (sweep) terms, from
the ``service`` runs' ``sweep_shard`` steps.

``--rescale-phase2 SCALE.json``: the same for the cef-aware Phase-2 terms, from the
``service`` runs (one worker: the Phase-2 steps' seconds, as a share of the run's CPU).
First each accelerator's ``rounds_growth`` gets a point at the runs' grid and
environment count: the geometric mean over the runs of measured Phase-2 runs over the
model's round-0 pilot (it varies by robot, 4–19× for A1/A4 at 10,000 environments and
G = 32, ~1,100× at G = 64; an accelerator or grid with no point is priced at the rounds'
cap). Then Phase 2 is priced in the kernel regime each run took (at its measured runs):
a run in the environment-bitset regime gives ``bitset_work``'s price directly ((CPU −
const) / bitset_work, the geometric mean over the runs; the small campaigns' fit left
it 0 for A1 and A2); in the pass regime, an accelerator whose predicted runs are within
2× of the measured ones gets its size terms scaled, not the per-step constant.
Elsewhere the error is in the runs, not in their price, and is left. ``--rounds-only`` /
``--price-only`` do one of the two; ``--accelerators`` keeps those accelerators' runs.

The fit (``cefsim.cost.fit_model``) is linear least squares per step on the features of
``cefsim.cost`` (voxels: per robot, in ``G³``/``G²``/``G`` with a motion-length term;
CPU: per step and accelerator/mode; memory: bytes per row, voxel, word and obstacle
voxel); then the model predicts every measured campaign from its spec alone and the
table shows predicted / measured. The machine is shared: load averages are printed.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import gc
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cefsim import cost  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def release_memory() -> None:
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except OSError:
        pass


class Meter:
    """Peak RSS of the process between ``start()`` and ``stop()`` (5 ms sampling)."""

    def __init__(self):
        self.peak = 0
        self._on = False
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while True:
            if self._on:
                self.peak = max(self.peak, rss_bytes())
            time.sleep(0.005)

    def measure(self, fn):
        """``(result, {cpu, wall, peak, start_rss})`` of ``fn()``."""
        start = rss_bytes()
        self.peak = start
        self._on = True
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        self._on = False
        self.peak = max(self.peak, rss_bytes())
        return out, {"cpu": cpu, "wall": wall, "peak": self.peak, "start_rss": start}


# --- 1. geometry ---------------------------------------------------------------------


def geometry_points(quick: bool) -> list[dict]:
    from cefsim.accelerators import encode_image
    from cefsim.accelerators.octree import _encode
    from cefsim.motion_set import MotionSet, generate_roadmap, sweep_roadmap

    poses_list = (256, 2048) if quick else (256, 2048, 16384)
    grids = (8, 16, 32, 64) if quick else (8, 16, 32, 64, 128)
    points = []
    for robot in cost.CALIBRATED_ROBOTS:
        for poses in poses_list:
            motions = 2 * poses
            roadmap = generate_roadmap(robot, poses, motions, 32, 1)
            for grid in grids:
                n = 96 if grid <= 64 else 24
                pick = np.linspace(0, len(roadmap.edges) - 1, n).round().astype(int)
                sub = dataclasses.replace(roadmap, edges=roadmap.edges[pick], grid=grid)
                c0 = time.process_time()
                part = sweep_roadmap(sub, 0, n)
                sweep_cpu = time.process_time() - c0
                indptr = np.concatenate([[0], np.cumsum(part.counts)]).astype(np.int64)
                ms = MotionSet(robot, grid, sub.reach_m, sub.poses, sub.edges, indptr, part.voxels.astype(np.int32))
                boxes = np.diff(encode_image("A2", ms).indptr)
                _, nodes = _encode(ms.swept_voxels, indptr, grid.bit_length() - 1, 1)
                point = {
                    "robot": robot, "poses": poses, "motions": motions, "grid": grid, "sampled": n,
                    "voxels": float(part.counts.mean()), "boxes": float(boxes.mean()),
                    "nodes": float(nodes.mean()), "nodes_max": int(nodes.max()), "sweep_cpu_per_motion": sweep_cpu / n,
                }
                points.append(point)
                print(f"  {robot:8} P={poses:6} G={grid:4}: voxels/motion {point['voxels']:9.1f}  boxes {point['boxes']:7.1f}  "
                      f"nodes {point['nodes']:7.1f} (max {point['nodes_max']})", flush=True)
    return points


# --- 2. campaigns --------------------------------------------------------------------

QUICK_CONFIGS = [
    dict(robot="al5d", poses=128, motions=256, grid=16, envs=100, densities=["D2"]),
    dict(robot="jaco2", poses=256, motions=512, grid=32, envs=100, densities=["D1", "D3"]),
]
FULL_CONFIGS = [
    dict(robot="al5d", poses=256, motions=512, grid=16, envs=200, densities=["D2"]),
    dict(robot="al5d", poses=512, motions=1024, grid=32, envs=200, densities=["D1", "D4"]),
    dict(robot="jaco2", poses=256, motions=512, grid=16, envs=200, densities=["D3"]),
    dict(robot="jaco2", poses=512, motions=1024, grid=32, envs=200, densities=["D2"]),
    dict(robot="jaco2", poses=128, motions=256, grid=64, envs=100, densities=["D1"]),
    dict(robot="puma761", poses=256, motions=512, grid=16, envs=200, densities=["D1"]),
    dict(robot="puma761", poses=384, motions=768, grid=32, envs=200, densities=["D2", "D4"]),
]


# Few sampled bits per motion: Phase 2 takes the environment-bitset kernel
# (cefsim.analysis.phase2.prefer_env_bitsets), as cef-aware does at paper scale.
BITSET_CONFIGS = [
    dict(robot="jaco2", poses=512, motions=1024, grid=32, envs=2000, densities=["D1"],
         accelerators=["A1", "A2", "A4"], runs=[{"mode": "cef-aware", "M": 8}, {"mode": "cef-aware", "M": 32}]),
    dict(robot="puma761", poses=256, motions=512, grid=32, envs=2000, densities=["D3"],
         accelerators=["A1", "A2", "A4"], runs=[{"mode": "cef-aware", "M": 16}]),
    # paper scale, one density (A1 is left out: its whole-campaign process needs ~10 GiB today)
    dict(robot="jaco2", poses=16384, motions=32768, grid=32, envs=10_000, densities=["D1"],
         accelerators=["A2", "A4"], runs=[{"mode": "cef-aware"}]),
]
SAMPLING_MARGINS = (0.025, 0.01, 0.004)
WARM_UP = [dict(robot="al5d", poses=32, motions=48, grid=16, envs=8, densities=["D2"])]


def campaign_points(configs: list[dict], meter: Meter) -> list[dict]:
    from cefsim import campaign as C
    from cefsim.spec import parse_spec

    points = []
    for index, cfg in enumerate(configs):
        # sampled modes at several margins, so the FI-run terms are not confounded with a constant
        margin = SAMPLING_MARGINS[index % len(SAMPLING_MARGINS)]
        base = {
            "robot": cfg["robot"],
            "motion_set": {"poses": cfg["poses"], "motions": cfg["motions"], "grid": cfg["grid"], "seed": 1},
            "environments": {"densities": cfg["densities"], "count": cfg["envs"], "seed": 2},
        }
        release_memory()
        spec0 = parse_spec({**base, "accelerator": "A1"})
        motion_set, m_sweep = meter.measure(lambda: C.prepare_motion_set(spec0))
        envs, m_envs = {}, {"cpu": 0.0, "wall": 0.0, "peak": 0, "start_rss": rss_bytes()}
        for label in spec0.density_labels():
            envs[label], m = meter.measure(lambda: C.prepare_environments(spec0, label))
            m_envs = {"cpu": m_envs["cpu"] + m["cpu"], "wall": m_envs["wall"] + m["wall"],
                      "peak": max(m_envs["peak"], m["peak"]), "start_rss": m_envs["start_rss"]}
        swept = int(motion_set.swept_indptr[-1])
        print(f"\n{cfg['robot']} P={cfg['poses']} M={cfg['motions']} G={cfg['grid']} E={cfg['envs']}×{len(envs)}: "
              f"{swept:,} swept voxels; motion set {m_sweep['cpu']:.1f} cpu s, environments {m_envs['cpu']:.1f} cpu s; "
              f"load {os.getloadavg()[0]:.2f}", flush=True)
        shared = {
            "motion_set_bytes": len(motion_set.to_bytes()),
            "env_bytes": sum(len(e.to_bytes()) for e in envs.values()),
            "obstacle_voxels": int(sum(e.obstacle_voxels.size for e in envs.values())),
            "swept_voxels": swept,
            "density_percent": [float(e.density_percent) for e in envs.values()],
        }
        points.append({"kind": "shared", **cfg, **shared, "steps": {"motion_set": m_sweep, "environments": m_envs}})
        for acc in cfg.get("accelerators", cost.ACCELERATORS):
            release_memory()
            spec_a = parse_spec({**base, "accelerator": acc})
            try:
                image, m_image = meter.measure(lambda: C.prepare_image(spec_a, motion_set))
            except Exception as exc:  # A3 beyond its 2^a entries: refused, as a campaign would be
                print(f"  {acc}: refused ({exc})", flush=True)
                continue
            phase1, m_p1 = meter.measure(lambda: C.merge_phase1([C.phase1_shard(image, motion_set, 0, motion_set.n_motions)]))
            a_info = {
                "fault_sites": int(phase1.fault_sites), "phase1_rows": int(phase1.site.size),
                "image_bytes": len(image.to_bytes()), "phase1_bytes": len(phase1.to_bytes()),
                "words": int(image.indptr[-1]),
            }
            print(f"  {acc:9}: {a_info['fault_sites']:>12,} sites {a_info['phase1_rows']:>11,} rows; image {m_image['cpu']:.2f} "
                  f"phase 1 {m_p1['cpu']:.2f} cpu s", flush=True)
            for run in cfg.get("runs", [{"mode": m} for m in cost.MODES]):
                mode = run["mode"]
                spec = parse_spec({**base, "accelerator": acc,
                                   "error_margin": 0.025 if mode == "exhaustive" else margin, **run})
                plans, counts = {}, {}
                m_plan = {"cpu": 0.0, "wall": 0.0, "peak": 0}
                m_p2 = {"cpu": 0.0, "wall": 0.0, "peak": 0}
                for label, e in envs.items():
                    plans[label], m = meter.measure(lambda: C.plan_density(spec, label, phase1, image, e))
                    m_plan = {k: (max if k == "peak" else sum)([m_plan[k], m[k]]) for k in m_plan}
                    counts[label], m = meter.measure(
                        lambda: C.merge_phase2([C.phase2_shard(plans[label], image, motion_set, e, 0, motion_set.n_motions, phase1)]))
                    m_p2 = {k: (max if k == "peak" else sum)([m_p2[k], m[k]]) for k in m_p2}
                results = C.CampaignResults(spec, motion_set, image, phase1, envs, plans, counts)
                report, m_report = meter.measure(lambda: C.finish_report(results))
                files, m_bundle = meter.measure(lambda: C.bundle_files(results, report))
                fi_runs = int(sum(int(c.n_eval.sum()) for c in counts.values()))
                stored = {
                    "plan_bytes": sum(len(p.to_bytes()) for p in plans.values()),
                    "counts_bytes": sum(len(c.to_bytes()) for c in counts.values()),
                    "bundle_bytes": sum(len(b) for b in files.values()),
                    "parquet_bytes": len(files[f"bits-{acc}.parquet"]),
                }
                steps = {"image": m_image, "phase1": m_p1, "plan": m_plan, "phase2": m_p2, "report": m_report, "bundle": m_bundle}
                peak = max(s["peak"] for s in steps.values())
                points.append({
                    "kind": "campaign", **cfg, **shared, **a_info, **stored, "accelerator": acc, "mode": mode,
                    "fi_runs": fi_runs, "plan_sites": int(sum(p.sites.size for p in plans.values())),
                    "steps": steps, "peak": peak, "base_rss": m_sweep["start_rss"], "spec": spec.canonical(),
                })
                print(f"    {mode:10}: FI runs {fi_runs:>14,}  plan {m_plan['cpu']:6.2f}  phase 2 {m_p2['cpu']:7.2f}  "
                      f"report {m_report['cpu']:5.2f}  bundle {m_bundle['cpu']:5.2f} cpu s  peak {peak / 2**20:7.0f} MiB", flush=True)
                del results, report, files, plans, counts
            del image, phase1
    return points


# --- 3. fit -------------------------------------------------------------------------

CPU_FEATURES = {
    "motion_set": ["const", "poses", "swept_voxels"],
    "environments": ["const", "env_count", "obstacle_voxels"],
    "image": ["const", "swept_voxels", "fault_sites"],
    "phase1": ["const", "fault_sites", "swept_voxels", "rows"],
    "plan": ["const", "rows", "plan_sites"],
    "phase2": ["const", "fi_runs", "env_motions", "env_sweep"],
    "report": ["const", "rows", "words", "plan_sites"],
    "bundle": ["const", "rows", "words", "swept_voxels", "obstacle_voxels"],
}
ITEM_FEATURES = ["swept_voxels", "obstacle_voxels", "words", "rows", "plan_sites"]


def nnls(rows: list[dict], names: list[str], target: list[float], floor: float) -> dict:
    """Non-negative least squares in relative terms: minimise Σ ((Xβ − y) / (y + floor))²."""
    from scipy.optimize import nnls as _nnls

    X = np.array([[1.0 if n == "const" else r[n] for n in names] for r in rows], dtype=float)
    y = np.asarray(target, dtype=float)
    w = 1.0 / (y + floor)
    scale = np.maximum(np.abs(X).max(axis=0), 1e-300)  # condition the columns
    beta, _ = _nnls(X / scale * w[:, None], y * w, maxiter=10_000)
    return {n: float(b / s) for n, b, s in zip(names, beta, scale)}


def in_bitset_regime(point: dict) -> bool:
    """Whether Phase 2 took the environment-bitset kernel (as ``cefsim.cost`` predicts it)."""
    return point["mode"] == "cef-aware" and point["accelerator"] in cost.BITSET_ACCELERATORS and cost.bitset_regime(
        point["plan_sites"] / len(point["densities"]), point["motions"], point["density_percent"])


def measured_sizes(point: dict) -> dict:
    """The model's size features, from what a measured campaign actually had."""
    d = len(point["densities"])
    return {
        "motions": point["motions"], "poses": point["poses"], "swept_voxels": point["swept_voxels"],
        "words": point["words"], "fault_sites": point["fault_sites"], "rows": point["phase1_rows"],
        "env_count": point["envs"] * d, "obstacle_voxels": point["obstacle_voxels"],
        "env_motions": point["envs"] * d * point["motions"],
        "env_sweep": point["obstacle_voxels"] * point["swept_voxels"] / point["grid"] ** 3,
        "fi_runs": point["fi_runs"], "plan_sites": point["plan_sites"],
        "bitset_work": point["fi_runs"] * point["swept_voxels"] / point["motions"] / 64.0,
    }


def fit_voxels(geometry: list[dict]) -> dict:
    from cefsim.robots import load_robot

    robots = {}
    for robot in sorted({g["robot"] for g in geometry}):
        pts = [g for g in geometry if g["robot"] == robot]
        dof = load_robot(robot).dof
        feats = []
        for g in pts:
            x = (g["motions"] / g["poses"] ** 2) ** (1.0 / dof)
            G = float(g["grid"])
            feats.append({"a0": G**3, "a1": G**3 * x, "b0": G**2, "b1": G**2 * x, "c": G})
        coef = nnls(feats, ["a0", "a1", "b0", "b1", "c"], [g["voxels"] for g in pts], 0.0)
        coef["dof"] = dof
        for name in ("boxes", "nodes"):
            slope, icept = np.polyfit(np.log([g["voxels"] for g in pts]), np.log([g[name] for g in pts]), 1)
            coef[f"{name}_exp"], coef[f"{name}_scale"] = float(slope), float(np.exp(icept))
        robots[robot] = coef
    return robots


def fit_model(raw: dict) -> dict:
    model = {"robots": fit_voxels(raw["geometry"])}
    shared = [p for p in raw["campaigns"] if p["kind"] == "shared"]
    camps = [p for p in raw["campaigns"] if p["kind"] == "campaign"]
    for p in shared:
        d = len(p["densities"])
        p["sizes"] = {"poses": p["poses"], "swept_voxels": p["swept_voxels"], "env_count": p["envs"] * d,
                      "obstacle_voxels": p["obstacle_voxels"]}
    for p in camps:
        p["sizes"] = measured_sizes(p)

    # Phase-1 rows per site that can have an effect, and CEF groups (cef-aware plans)
    share = {}
    first = {}
    for p in camps:
        first.setdefault((p["robot"], p["poses"], p["grid"], p["accelerator"]), p)
    for acc in cost.ACCELERATORS:
        ratios = []
        for p in (q for q in first.values() if q["accelerator"] == acc):
            c = model["robots"][p["robot"]]
            v = p["swept_voxels"] / p["motions"]
            if acc in ("A3", "A3_scaled"):
                basis = min(p["words"] / p["motions"], cost._power(c, "nodes", v)) * p["fault_sites"] / p["words"] * p["motions"]
            elif acc == "A4":
                basis = p["swept_voxels"]
            else:
                basis = p["fault_sites"]
            ratios.append(p["phase1_rows"] / basis)
        share[acc] = float(np.mean(ratios)) if ratios else 1.0
    model["row_share"] = share

    # Effective CEF groups H(rows) = a·rows^b: more rows, more CEF values with enough bits
    # to need a full Leveugle sample (A2 at paper scale: ~800 groups; A1, A4: ≤ 7 values).
    groups = {}
    for acc in cost.ACCELERATORS:
        pts = [p for p in camps if p["accelerator"] == acc and p["mode"] == "cef-aware" and p["spec"]["M"] is None]
        best = (math.inf, 1.0, 0.0)
        for b in np.linspace(0.0, 1.0, 51):
            for a in np.logspace(-3, 4, 281):
                err = 0.0
                for p in pts:
                    rows, d = p["phase1_rows"], len(p["densities"])
                    H = max(1.0, min(a * rows**b, rows))
                    margin = p["spec"]["error_margin"]
                    per = min(rows / H, math.ceil(cost._leveugle(rows / H, p["spec"]["confidence"], margin)))
                    err += math.log(max(H * per * d, 1.0) / max(p["plan_sites"], 1.0)) ** 2
                best = min(best, (err, float(a), float(b)))
        groups[acc] = {"scale": best[1], "exp": best[2]}
    model["cef_groups"] = groups
    # With a given M every non-empty CEF group gives min(N_h, M) bits: count the groups.
    nonempty = {}
    for acc in cost.ACCELERATORS:
        pts = [p for p in camps if p["accelerator"] == acc and p["mode"] == "cef-aware" and p["spec"]["M"] is not None]
        if pts:
            nonempty[acc] = float(np.median([p["plan_sites"] / len(p["densities"]) / p["spec"]["M"] for p in pts]))
    model["cef_groups_nonempty"] = nonempty

    cpu = {"motion_set": {}}
    for robot in sorted({p["robot"] for p in shared}):  # sweeping cost per voxel differs by robot (links, shapes)
        pts = [p for p in shared if p["robot"] == robot]
        cpu["motion_set"][robot] = nnls([p["sizes"] for p in pts], CPU_FEATURES["motion_set"],
                                        [p["steps"]["motion_set"]["cpu"] for p in pts], 0.05)
    cpu["environments"] = nnls([p["sizes"] for p in shared], CPU_FEATURES["environments"],
                               [p["steps"]["environments"]["cpu"] for p in shared], 0.05)
    for step in ("image", "phase1"):
        cpu[step] = {}
        for acc in cost.ACCELERATORS:
            pts = [q for q in first.values() if q["accelerator"] == acc]
            cpu[step][acc] = nnls([p["sizes"] for p in pts], CPU_FEATURES[step], [p["steps"][step]["cpu"] for p in pts], 0.05)
    cpu["plan"] = {}
    for mode in cost.MODES:
        pts = [p for p in camps if p["mode"] == mode]
        cpu["plan"][mode] = nnls([p["sizes"] for p in pts], CPU_FEATURES["plan"], [p["steps"]["plan"]["cpu"] for p in pts], 0.05)
    cpu["phase2"] = {}
    cpu["phase2_bitsets"] = {}
    for acc in cost.BITSET_ACCELERATORS:
        pts = [p for p in camps if p["mode"] == "cef-aware" and p["accelerator"] == acc and in_bitset_regime(p)]
        if pts:
            cpu["phase2_bitsets"][acc] = nnls([p["sizes"] for p in pts], ["const", "bitset_work"],
                                              [p["steps"]["phase2"]["cpu"] for p in pts], 0.05)
    for acc in cost.ACCELERATORS:
        for mode in cost.MODES:
            pts = [p for p in camps if p["mode"] == mode and p["accelerator"] == acc and not in_bitset_regime(p)]
            cpu["phase2"][f"{acc}/{mode}"] = nnls(
                [p["sizes"] for p in pts], CPU_FEATURES["phase2"], [p["steps"]["phase2"]["cpu"] for p in pts], 0.05)
    cpu["report"] = {}
    for mode in cost.MODES:  # per-bit models differ: exact (exhaustive) or per CEF group
        pts = [p for p in camps if p["mode"] == mode]
        cpu["report"][mode] = nnls([p["sizes"] for p in pts], CPU_FEATURES["report"], [p["steps"]["report"]["cpu"] for p in pts], 0.05)
    cpu["bundle"] = nnls([p["sizes"] for p in camps], CPU_FEATURES["bundle"], [p["steps"]["bundle"]["cpu"] for p in camps], 0.05)
    model["cpu"] = cpu

    # Process base: RSS before the first campaign's motion set (imports, compiled kernels).
    # Whole: the campaign's peak over all steps (the report and bundle steps gather every
    # row today). Compute: the peak of the image, Phase 1, plan and Phase 2 steps — what a
    # process working on one shard holds per item (SPEC §13 layout).
    base = float(min(p["base_rss"] for p in camps))
    whole = nnls([p["sizes"] for p in camps], ITEM_FEATURES, [max(p["peak"] - base, 0.0) for p in camps], 50e6)
    compute_peak = [max(p["steps"][s]["peak"] for s in ("image", "phase1", "plan", "phase2")) for p in camps]
    compute = nnls([p["sizes"] for p in camps], ITEM_FEATURES, [max(c - base, 0.0) for c in compute_peak], 50e6)
    # Sharded layout (cefsim.cost._sharded_steps): the shard process takes the compute
    # coefficients; the whole-campaign items every step holds (motion set, image) and the
    # report's per-word arrays are bytes per item, the per-word one measured at paper scale
    # (PUMA 761 × A1: docs/DECISIONS.md) — the calibration campaigns are too small to fit it.
    sharded = dict(cost.load_model()["memory"]["per_item_sharded"])
    sharded.update({k: compute[k] for k in ("swept_voxels", "rows", "plan_sites", "obstacle_voxels")})
    model["memory"] = {"base": base, "per_item": whole, "per_item_compute": compute, "per_item_sharded": sharded}
    stored_target = [
        p["motion_set_bytes"] + p["env_bytes"] + p["image_bytes"] + p["phase1_bytes"] + p["plan_bytes"]
        + p["counts_bytes"] + p["bundle_bytes"] for p in camps
    ]
    model["stored"] = nnls([p["sizes"] for p in camps], ITEM_FEATURES, stored_target, 1e5)
    model["machine"] = {"cpu_count": raw["cpu_count"], "loadavg": raw["loadavg"],
                        "calibration_seconds": round(raw["wall_seconds"]), "date": time.strftime("%Y-%m-%d")}
    return model


def validation(raw: dict, model: dict) -> tuple[str, dict]:
    """Each measured campaign predicted from its spec alone (peak: whole layout, as measured)."""
    from cefsim.spec import parse_spec

    quantities = ("fault_sites", "phase1_rows", "fi_runs", "cpu_seconds", "peak_bytes", "stored_bytes")
    logs = {q: [] for q in quantities}
    lines = [f"{'campaign':44} " + " ".join(f"{q:>13}" for q in quantities) + "   (predicted / measured)"]
    shared = {(p["robot"], p["poses"], p["grid"]): p for p in raw["campaigns"] if p["kind"] == "shared"}
    for p in (q for q in raw["campaigns"] if q["kind"] == "campaign"):
        est = cost.estimate(parse_spec(p["spec"]), layout="whole", model=model)
        sh = shared[(p["robot"], p["poses"], p["grid"])]
        measured = {
            "fault_sites": p["fault_sites"], "phase1_rows": p["phase1_rows"], "fi_runs": p["fi_runs"],
            "cpu_seconds": sum(s["cpu"] for s in p["steps"].values()) + sum(s["cpu"] for s in sh["steps"].values()),
            "peak_bytes": p["peak"],
            "stored_bytes": p["motion_set_bytes"] + p["env_bytes"] + p["image_bytes"] + p["phase1_bytes"]
            + p["plan_bytes"] + p["counts_bytes"] + p["bundle_bytes"],
        }
        ratios = {q: getattr(est, q) / max(measured[q], 1e-9) for q in quantities}
        for q, r in ratios.items():
            logs[q].append(abs(math.log(max(r, 1e-12))))
        name = f"{p['robot']} M={p['motions']} G={p['grid']} {p['accelerator']} {p['mode']}"
        lines.append(f"{name:44} " + " ".join(f"{ratios[q]:13.2f}" for q in quantities)
                     + f"   cpu {est.cpu_seconds:.1f}/{measured['cpu_seconds']:.1f} s")
    geo = []
    for g in raw["geometry"]:
        r = cost.voxels_per_motion(g["robot"], g["grid"], g["poses"], g["motions"], model) / g["voxels"]
        geo.append(abs(math.log(r)))
        lines.append(f"voxels per motion {g['robot']:8} P={g['poses']:6} G={g['grid']:4}: predicted / measured {r:.2f}")
    logs["voxels_per_motion"] = geo
    error = {q: {"geomean": float(math.exp(np.mean(v))), "worst": float(math.exp(np.max(v)))} for q, v in logs.items() if v}
    return "\n".join(lines), error


PAPER_BASE = {"motion_set": {"poses": 16384, "motions": 32768, "grid": 32, "seed": 1},
              "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 10_000, "seed": 2}}
BOUNDS = {"robot": "puma761", "accelerator": "A1", "mode": "exhaustive",
          "motion_set": {"poses": 65_536, "motions": 131_072, "grid": 128, "seed": 1},
          "environments": {"densities": ["D1", "D2", "D3", "D4", 0.5, 1.5, 2.5, 3.5], "count": 100_000, "seed": 2}}


def admission_summary(model: dict) -> str:
    """The paper preset (SPEC §14; relative margin at its rounds' cap too) and the bounds
    spec against the default budgets."""
    from cefsim.spec import parse_spec

    budgets = cost.DEFAULT_BUDGETS
    lines = [f"default budgets: {budgets.cpu_seconds:,.0f} CPU s, {budgets.stored_bytes / 2**30:,.0f} GiB stored, "
             f"{budgets.memory_bytes / 2**30:,.0f} GiB per process"]
    worst = {}
    for robot in cost.CALIBRATED_ROBOTS:
        for acc in cost.ACCELERATORS:
            for mode in cost.MODES:
                spec = parse_spec({**PAPER_BASE, "robot": robot, "accelerator": acc, "mode": mode})
                for variant in (spec, spec.model_copy(update={"margin": "relative"})):
                    est = cost.estimate(variant, model=model)
                    name = f"{robot} {acc} {mode}" + (" relative" if variant is not spec else "")
                    for q in ("cpu_seconds", "stored_bytes", "peak_bytes", "peak_bytes_whole"):
                        if getattr(est, q) > worst.get(q, (0, ""))[0]:
                            worst[q] = (getattr(est, q), name)
                    if not cost.verdict(est, budgets)["admitted"]:
                        lines.append(f"REFUSED: {name}: {cost.verdict(est, budgets)['error']['message']}")
    for q, (value, name) in worst.items():
        shown = f"{value:,.0f} s" if q == "cpu_seconds" else f"{value / 2**30:,.2f} GiB"
        lines.append(f"paper preset, largest {q}: {shown} ({name})")
    bounds = cost.estimate(parse_spec(BOUNDS), model=model)
    lines.append(f"bounds spec: {bounds.cpu_seconds:,.0f} CPU s, {bounds.stored_bytes / 2**30:,.0f} GiB stored, "
                 f"{bounds.peak_bytes / 2**30:,.0f} GiB per process → {cost.verdict(bounds, budgets)['error']}")
    return "\n".join(lines)


def geomean(values: list[float]) -> float:
    return math.exp(sum(math.log(v) for v in values) / len(values))


def scale_terms(model: dict, record: str, acc: str, table: dict, values: list[float], paths: list[str],
                keep: tuple[str, ...] = ()) -> float:
    """Scale ``table``'s CPU terms (but ``keep``) by the geometric mean of measured /
    predicted ``values``; the product of the factors so far is kept in ``model[record]``."""
    factor = geomean(values)
    for name in table:
        if name not in keep:
            table[name] *= factor
    previous = model.setdefault(record, {}).get(acc, {}).get("factor", 1.0)
    model[record][acc] = {"factor": previous * factor, "runs": len(values), "from": [Path(p).name for p in paths]}
    return factor


def rescale_phase1(paths: list[str], out: str) -> None:
    """Scale each accelerator's Phase-1 CPU terms to paper-scale ``bench/scale.py`` runs."""
    model = json.loads(Path(out).read_text())
    ratios: dict[str, list[float]] = {}
    for path in paths:
        for run in json.loads(Path(path).read_text())["runs"]:
            pred = (run.get("pred") or {}).get("cpu")
            if run.get("case") == "phase1" and run.get("status") == "ok" and pred and run.get("cpu"):
                ratios.setdefault(run["accelerator"], []).append(float(run["cpu"]) / float(pred))
    apply_scales(model, "phase1_rescaled", ratios, lambda acc: model["cpu"]["phase1"][acc], paths, out, "Phase-1 CPU")


def apply_scales(model: dict, record: str, ratios: dict[str, list[float]], table_of, paths: list[str], out: str,
                 what: str) -> None:
    """Scale each key's CPU terms (``table_of(key)``) by the geometric mean of its measured
    / predicted ``ratios``, print the spread before and after, and write the model."""
    for key, values in sorted(ratios.items()):
        factor = scale_terms(model, record, key, table_of(key), values, paths)
        spread = [v / factor for v in values]
        print(f"{key}: {len(values)} runs, {what} measured / predicted {min(values):.2f}-{max(values):.2f} -> terms x "
              f"{factor:.3f}, after {min(spread):.2f}-{max(spread):.2f}")
    Path(out).write_text(json.dumps(model, indent=1, sort_keys=True) + "\n")
    print(f"model -> {out}")


def step_cpu(run: dict, step: str) -> float:
    """CPU seconds of a service run's step: its seconds as a share of the run's CPU."""
    return run["steps"][step][0] * float(run["cpu"]) / sum(v[0] for v in run["steps"].values())


def rescale_sweep(paths: list[str], out: str) -> None:
    """Scale each robot's motion-set (sweep) CPU terms to paper-scale service runs."""
    from cefsim.spec import parse_spec

    model = json.loads(Path(out).read_text())
    ratios: dict[str, list[float]] = {}
    for path in paths:
        for run in json.loads(Path(path).read_text())["runs"]:
            if not (run.get("case") == "service" and run.get("status") == "ok" and run.get("steps", {}).get("sweep_shard")):
                continue
            est = cost.estimate(parse_spec(scale_run_spec(run)), model=model)
            ratios.setdefault(run["robot"], []).append(step_cpu(run, "sweep_shard") / dict(est.cpu_by_step)["motion_set"])
    apply_scales(model, "motion_set_rescaled", ratios, lambda robot: model["cpu"]["motion_set"][robot], paths, out,
                 "sweep CPU")


def scale_run_spec(run: dict) -> dict:
    """The spec of a ``bench/scale.py`` run: its ``spec`` field, or (runs recorded before
    it was kept) ``scale.spec_of`` on the run's sizes."""
    if run.get("spec"):
        return run["spec"]
    from types import SimpleNamespace

    from scale import spec_of  # bench/scale.py, beside this file

    sizes = SimpleNamespace(poses=run["poses"], motions=run["motions"], count=run["count"], margin=None)
    return spec_of(run["robot"], run["grid"], run["accelerator"], sizes, run["densities"], run.get("address_bits"))


def rescale_phase2(paths: list[str], out: str, rounds: bool = True, price: bool = True,
                   accelerators: list[str] | None = None) -> None:
    """Set rounds growth (``rounds``) and price the cef-aware Phase 2 (``price``) from paper-scale service runs."""
    from cefsim.spec import parse_spec

    model = json.loads(Path(out).read_text())
    runs = [run for path in paths for run in json.loads(Path(path).read_text())["runs"]
            if run.get("case") == "service" and run.get("status") == "ok" and run.get("where") == "1 worker"
            and run.get("steps", {}).get("phase2_shard") and run.get("fi_runs")
            and (accelerators is None or run["accelerator"] in accelerators)]
    growth = model["rounds_growth"].setdefault("cef-aware", {})
    measured: dict[tuple[str, int, int], list[tuple[float, str]]] = {}
    for run in runs if rounds else ():
        est = cost.estimate(parse_spec(scale_run_spec(run)), model=model)
        key = (run["accelerator"], int(run["grid"]), int(run["count"]))
        measured.setdefault(key, []).append((float(run["fi_runs"]) / float(est.fi_runs_round0), run["robot"]))
    for (acc, grid, E), values in sorted(measured.items()):  # a point per grid and environment count: the runs' geometric mean
        by_grid = growth.get(acc, {})
        if not isinstance(by_grid, dict):  # points measured before grids were told apart: the paper's G = 32
            by_grid = {"32": by_grid}
        points = {int(e): float(g) for e, g in by_grid.get(str(grid), [])}
        points[E] = round(geomean([v for v, _ in values]), 3)
        print(f"{acc}: rounds growth at G = {grid}, {E:,} environments {points[E]} (" +
              ", ".join(f"{robot} {v:.2f}" for v, robot in values) + ")")
        by_grid[str(grid)] = [[e, g] for e, g in sorted(points.items())]
        growth[acc] = by_grid
    if not price:
        Path(out).write_text(json.dumps(model, indent=1, sort_keys=True) + "\n")
        print(f"model -> {out}")
        return
    ratios: dict[str, list[float]] = {}
    bitset_price: dict[str, list[float]] = {}
    # the terms are priced at the paper's grid; a run at another grid sets that grid's factor
    other_grids = [run for run in runs if int(run["grid"]) != cost.PAPER_GRID]
    for run in runs:
        if int(run["grid"]) != cost.PAPER_GRID:
            continue
        acc = run["accelerator"]
        spec = parse_spec(scale_run_spec(run))
        est = cost.estimate(spec, model=model)
        phase2_cpu = step_cpu(run, "phase2_shard")
        measured_sizes = cost._with_runs(cost.sizes(spec, model), float(run["fi_runs"]), "cef-aware")
        if acc in model["cpu"].get("phase2_bitsets", {}) and cost.bitset_regime(
                measured_sizes["plan_sites"], measured_sizes["motions"], cost.density_percents(spec)):
            # the bitset kernel: ∝ bits × |S_m| × E / 64 (bitset_work) at the measured runs
            const = model["cpu"]["phase2_bitsets"][acc].get("const", 0.0)
            bitset_price.setdefault(acc, []).append(max(phase2_cpu - const, 1e-9) / measured_sizes["bitset_work"])
            continue
        runs_ratio = float(est.fi_runs) / float(run["fi_runs"])
        if not 0.5 <= runs_ratio <= 2.0:
            print(f"{acc}: predicted Phase-2 runs {runs_ratio:.1f}x the measured ({run['robot']} G={run['grid']}); "
                  "its price is left")
            continue
        # the per-step constant is a fixed overhead: the size terms carry the error
        const = model["cpu"]["phase2"][f"{acc}/cef-aware"].get("const", 0.0)
        ratios.setdefault(acc, []).append(max(phase2_cpu - const, 1e-9) / max(dict(est.cpu_by_step)["phase2"] - const, 1e-9))
    for acc, values in sorted(ratios.items()):
        factor = scale_terms(model, "phase2_rescaled", acc, model["cpu"]["phase2"][f"{acc}/cef-aware"], values, paths,
                             keep=("const",))
        print(f"{acc}: {len(values)} runs, Phase-2 CPU measured / predicted {min(values):.2f}-{max(values):.2f} "
              f"-> terms x {factor:.3f}")
    for acc, values in sorted(bitset_price.items()):
        # set, not scaled: the small campaigns' fit left it 0 for A1 and A2 (their bitset
        # Phase 2 is too short there to tell from the constant)
        coef = geomean(values)
        model["cpu"]["phase2_bitsets"][acc]["bitset_work"] = coef
        model.setdefault("phase2_bitsets_priced", {})[acc] = {
            "bitset_work": coef, "runs": len(values), "from": [Path(p).name for p in paths]}
        print(f"{acc}: {len(values)} runs in the bitset regime, s per bitset_work {min(values):.3g}-{max(values):.3g} "
              f"-> {coef:.3g}")
    grid_ratios: dict[tuple[str, int], list[float]] = {}
    terms_only = {**model, "phase2_grid": {}}
    for run in other_grids:
        est = cost.estimate(parse_spec(scale_run_spec(run)), model=terms_only)
        runs_ratio = float(est.fi_runs) / float(run["fi_runs"])
        if not 0.5 <= runs_ratio <= 2.0:
            print(f"{run['accelerator']}: predicted Phase-2 runs {runs_ratio:.1f}x the measured "
                  f"({run['robot']} G={run['grid']}); no grid factor from it")
            continue
        grid_ratios.setdefault((run["accelerator"], int(run["grid"])), []).append(
            step_cpu(run, "phase2_shard") / dict(est.cpu_by_step)["phase2"])
    for (acc, grid), values in sorted(grid_ratios.items()):
        model.setdefault("phase2_grid", {}).setdefault(acc, {})[str(grid)] = round(geomean(values), 3)
        print(f"{acc}: Phase-2 CPU at G = {grid} measured / terms {min(values):.2f}-{max(values):.2f} "
              f"-> factor {model['phase2_grid'][acc][str(grid)]}")
    Path(out).write_text(json.dumps(model, indent=1, sort_keys=True) + "\n")
    print(f"model -> {out}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few minutes: fewer sizes (model is then rough)")
    parser.add_argument("--raw", default=str(ROOT / "bench" / "out" / "calibration_raw.json"), help="where measurements go")
    parser.add_argument("--fit-only", help="fit from a raw file written earlier; measure nothing")
    parser.add_argument("--campaigns-from", help="reuse the (non-bitset) campaigns of a raw file written earlier")
    parser.add_argument("--geometry-from", help="reuse the geometry part of a raw file written earlier")
    parser.add_argument("--out", default=str(cost.MODEL_PATH), help="model file to write")
    parser.add_argument("--rescale-phase1", nargs="+", metavar="SCALE_JSON",
                        help="only scale the Phase-1 CPU terms to bench/scale.py phase1 runs (see above)")
    parser.add_argument("--rescale-phase2", nargs="+", metavar="SCALE_JSON",
                        help="only set rounds growth and scale the cef-aware Phase-2 CPU terms to bench/scale.py "
                             "service runs (see above)")
    parser.add_argument("--rounds-only", action="store_true",
                        help="with --rescale-phase2: only set rounds growth, leave the Phase-2 CPU terms")
    parser.add_argument("--price-only", action="store_true",
                        help="with --rescale-phase2: only price Phase 2, leave rounds growth")
    parser.add_argument("--accelerators", nargs="+", help="with --rescale-phase2: only these accelerators' runs")
    parser.add_argument("--rescale-sweep", nargs="+", metavar="SCALE_JSON",
                        help="only scale each robot's motion-set CPU terms to bench/scale.py service runs (see above)")
    args = parser.parse_args()
    if args.rescale_phase2:
        rescale_phase2(args.rescale_phase2, args.out, rounds=not args.price_only, price=not args.rounds_only,
                       accelerators=args.accelerators)
        return 0
    if args.rescale_phase1:
        rescale_phase1(args.rescale_phase1, args.out)
        return 0
    if args.rescale_sweep:
        rescale_sweep(args.rescale_sweep, args.out)
        return 0
    print(f"load average {os.getloadavg()} on {os.cpu_count()} cores (shared machine)", flush=True)
    if args.fit_only:
        raw = json.loads(Path(args.fit_only).read_text())
    else:
        t0 = time.perf_counter()
        meter = Meter()
        if args.geometry_from:  # deterministic: the same roadmaps and sweeps give the same counts
            geometry = json.loads(Path(args.geometry_from).read_text())["geometry"]
        else:
            print("== geometry: voxels, boxes, octree nodes per motion", flush=True)
            geometry = geometry_points(args.quick)
        print(f"== campaigns (step by step, in process) after {time.perf_counter() - t0:.0f} s", flush=True)
        print("(warm-up: compiles every kernel once, not recorded)", flush=True)
        campaign_points(WARM_UP, meter)
        if args.campaigns_from:  # reuse measured campaigns, measure only the bitset regime
            campaigns = [p for p in json.loads(Path(args.campaigns_from).read_text())["campaigns"]
                         if not p.get("bitset_regime")]
        else:
            campaigns = campaign_points(QUICK_CONFIGS if args.quick else FULL_CONFIGS, meter)
        print("== Phase 2 in the environment-bitset regime", flush=True)
        bitset = campaign_points(BITSET_CONFIGS[:1] if args.quick else BITSET_CONFIGS, meter)
        campaigns += [{**p, "bitset_regime": True} for p in bitset]
        raw = {"geometry": geometry, "campaigns": campaigns, "wall_seconds": time.perf_counter() - t0,
               "loadavg": os.getloadavg(), "cpu_count": os.cpu_count()}
        Path(args.raw).parent.mkdir(parents=True, exist_ok=True)
        Path(args.raw).write_text(json.dumps(raw, indent=1))
        print(f"measured in {raw['wall_seconds']:.0f} s → {args.raw}", flush=True)
    model = fit_model(raw)
    table, error = validation(raw, model)
    model["error"] = error
    # sections other benches measure (bench/fidelity.py, bench/scale.py: rounds_growth;
    # bench/mcu.py: mcu) are carried over from the file being replaced
    if Path(args.out).exists():
        previous = json.loads(Path(args.out).read_text())
        for key in ("rounds_growth", "mcu"):
            if key in previous and key not in model:
                model[key] = previous[key]
    Path(args.out).write_text(json.dumps(model, indent=1, sort_keys=True) + "\n")
    print(table)
    print("error (predicted / measured, from the spec alone): "
          + "; ".join(f"{k} geo-mean {v['geomean']:.2f}× worst {v['worst']:.2f}×" for k, v in error.items()))
    print(f"model → {args.out}")
    print(admission_summary(model))
    print(f"load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
