"""Multi-cell upsets at paper scale (SPEC §15): Phase 1/2 cost and FIT single vs MCU.

    PYTHONPATH=. .venv/bin/python bench/mcu.py [--accelerators A2 A4] [--interleave 1 2 4]
        [--motions N] [--sample 2000] [--count 10000] [--store /tmp/cef-bench-store]

jaco2, 16,384 poses, 32,768 motions, G = 32 (``cefsim.campaign.prepare_motion_set`` with
an ``ArtifactStore``), shares {1: 0.9, 2: 0.08, 3: 0.02}. Each accelerator runs in its
own process; in it, after a numba warm-up on 64 motions:

* single-bit Phase 1 (``run_phase1``) — the baseline — then event Phase 1
  (``run_event_phase1``) at every interleave: wall, CPU and peak RSS of each step (RSS
  sampled every 20 ms, so each step's own peak) and the wall and CPU ratios to the
  baseline (on a loaded machine the CPU ratio is the steadier one). A single call's
  time varies by ±30 % (DECISIONS), so the baseline and every interleave also run
  ``--repeat`` times, alternating, and ``min_ratio_to_single`` / ``min_cpu_ratio_to_single``
  compare the fastest of each (the judge of the ≤ 3× target);
* the report's passes over the event rows: word scores (``_word_scores``, once per
  density in a campaign) and the bits export's ``bit_cef`` (``chunked_bit_cef``);
* Phase 2 on D2 (``--count`` environments): ``--sample`` Phase 1 rows per event size,
  SDC-C against every environment, ``P(SDC | k)`` and the SPEC §15 FIT beside the
  single-bit FIT (size 1 at I = 1 is the single-bit model, exactly);
* SEC-DED on every word: DUE FIT, SDC FIT of what passes (residual Phase 1 and 2), and
  for each SIL whether no ECC / ECC at each interleave meets it (judged on the upper end
  of the FIT interval), with ECC's area overhead.

With ``--campaigns``, the whole mcu campaign as a user runs it, after the library
calls: ``cefsim run SPEC --out DIR --no-cache`` (cef-aware, D2, ``--count``
environments, the same shares) per accelerator × interleave, each a child process
(``bench/scale.py``'s ``run_child``: wall, CPU and peak RSS from its rusage) beside the
cost model's prediction (``cefsim estimate``), and from its report.json the single-bit
vs MCU FIT, the DUE FIT, SEC-DED without / with interleaving and the cheapest plan per
SIL (``mcu.mitigation.best``). ``--campaigns-only`` skips the library calls; ``--json
PATH`` also writes the campaigns' runs in ``bench/scale.py``'s format (spec, CPU, peak,
FI runs), which ``tests/cefsim/test_cost.py`` holds the cost model to.

The machine is shared: ``os.getloadavg()`` is printed beside the timings.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time

SHARES = {1: 0.9, 2: 0.08, 3: 0.02}


class Meter:
    """Wall, CPU and peak RSS (GiB, sampled) of a block."""

    def __init__(self):
        self.peak = 0.0
        self._stop = threading.Event()

    @staticmethod
    def rss() -> float:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 2**20
        return 0.0

    def _sample(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self.rss())
            time.sleep(0.02)

    def __enter__(self):
        self.peak = self.rss()
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu
        self.peak = max(self.peak, self.rss())

    def row(self) -> dict:
        return {"wall_s": round(self.wall, 2), "cpu_s": round(self.cpu, 2), "peak_rss_gib": round(self.peak, 2)}


def worker(name: str, args) -> dict:
    import numpy as np

    from cefsim.accelerators import encode_image, get_accelerator
    from cefsim.analysis.ecc import (
        due_fit,
        ecc_event_counts,
        ecc_event_sdc,
        run_ecc_phase1,
    )
    from cefsim.analysis.fit import SIL_BOUNDS, fit_rate, sil_level
    from cefsim.analysis.mitigation import ECC_CHECK_BITS
    from cefsim.campaign import prepare_environments, prepare_motion_set
    from cefsim.analysis.event_sdc import EventSdcCounts, event_sdc_counts, mcu_fit, p_sdc_by_size, sample_event_rows
    from cefsim.events import event_layout, run_event_phase1
    from cefsim.mcu import _word_scores, chunked_bit_cef
    from cefsim.phase1 import run_phase1
    from cefsim.spec import parse_spec
    from cefsim.store import ArtifactStore

    spec = parse_spec({"robot": "jaco2", "accelerator": name, "environments": {"densities": ["D2"], "count": args.count}})
    store = ArtifactStore(args.store)
    ms = prepare_motion_set(spec, store)
    envs = prepare_environments(spec, "D2", store)
    image = encode_image(name, ms)
    acc = get_accelerator(name)
    n = image.n_motions if args.motions is None else args.motions
    bits = acc.bits_cdm(image) * n // image.n_motions
    out = {"accelerator": name, "motions": n, "bits_cdm": bits, "load_before": os.getloadavg()}
    # numba warm-up (compilation excluded from the timings)
    run_phase1(image, ms, 0, 64)
    for interleave in args.interleave:
        lay = event_layout(image, interleave)
        p = run_event_phase1(image, ms, lay, list(SHARES), 0, 64)
        ecc = run_ecc_phase1(image, ms, lay, list(SHARES), 0, 64)
        few = sample_event_rows(p, 20, seed=1)
        event_sdc_counts(image, ms, lay, few, envs)
        ecc_event_sdc(image, ms, lay, few, envs)
    # min of --repeat calls of each, alternating (single, then every interleave, again)
    timings = {"single": [], **{i: [] for i in args.interleave}}
    for _ in range(args.repeat - 1):
        with Meter() as m:
            run_phase1(image, ms, 0, n)
        timings["single"].append((m.wall, m.cpu))
        for interleave in args.interleave:
            with Meter() as m:
                run_event_phase1(image, ms, event_layout(image, interleave), list(SHARES), 0, n)
            timings[interleave].append((m.wall, m.cpu))
    with Meter() as m:
        single = run_phase1(image, ms, 0, n)
    timings["single"].append((m.wall, m.cpu))
    fastest = lambda key: tuple(min(t[j] for t in timings[key]) for j in (0, 1))
    out["phase1_single"] = m.row() | {"rows": int(single.site.size), "fault_sites": int(single.fault_sites),
                                      "runs_wall_cpu": [[round(a, 3), round(b, 3)] for a, b in timings["single"]]}
    base, base_cpu = m.wall, m.cpu
    out["interleave"] = {}
    for interleave in args.interleave:
        lay = event_layout(image, interleave)
        entry = {}
        with Meter() as m:
            p1 = run_event_phase1(image, ms, lay, list(SHARES), 0, n)
        timings[interleave].append((m.wall, m.cpu))
        (w_min, c_min), (bw_min, bc_min) = fastest(interleave), fastest("single")
        entry["phase1"] = m.row() | {
            "rows": int(p1.event.size), "events": p1.events.tolist(), "ratio_to_single": round(m.wall / base, 2),
            "cpu_ratio_to_single": round(m.cpu / base_cpu, 2),
            "runs_wall_cpu": [[round(a, 3), round(b, 3)] for a, b in timings[interleave]],
            "min_ratio_to_single": round(w_min / bw_min, 2), "min_cpu_ratio_to_single": round(c_min / bc_min, 2),
            "load": os.getloadavg(),
        }  # fmt: skip
        # the report's passes over the event rows (per density: word scores; the bits
        # export once: bit_cef), priced per event row by the cost model
        with Meter() as m:
            cef_score, cs_score = np.zeros(int(image.indptr[-1])), np.zeros(int(image.indptr[-1]))
            _word_scores(p1, lay, SHARES, cef_score, cs_score)
        entry["report"] = {"word_scores": m.row()}
        with Meter() as m:
            chunked_bit_cef(p1, lay, SHARES)
        entry["report"]["bit_cef"] = m.row()
        sample = sample_event_rows(p1, args.sample, seed=7)
        with Meter() as m:
            counts = event_sdc_counts(image, ms, lay, sample, envs)
        entry["phase2"] = m.row() | {"events": int(sample.size), "environments": envs.n_environments, "load": os.getloadavg()}
        p = p_sdc_by_size(p1, counts)
        fit = mcu_fit(bits, p, SHARES, spec.fit_raw, acc.reuse_n)
        entry["p_sdc"] = {k: {kk: (round(vv, 9) if isinstance(vv, float) else vv) for kk, vv in v.items()} for k, v in p.items()}
        entry["fit_mcu"] = {k: round(v, 3) for k, v in fit["fit"].items()}
        entry["fit_by_size"] = {k: round(v["estimate"], 3) for k, v in fit["by_size"].items()}
        if interleave == 1:
            out["fit_single"] = {k: round(fit_rate(bits, p[1][k], spec.fit_raw, acc.reuse_n), 3) for k in ("estimate", "ci_low", "ci_high")}
        # SEC-DED on every word
        outcome_counts = ecc_event_counts(lay, list(SHARES), 0, n)
        due = due_fit(bits, outcome_counts, SHARES, spec.fit_raw, acc.reuse_n)
        with Meter() as m:
            ecc1 = run_ecc_phase1(image, ms, lay, list(SHARES), 0, n)
            ecc_sample = sample_event_rows(ecc1, args.sample, seed=8)
            _, ecc_sdc = ecc_event_sdc(image, ms, lay, ecc_sample, envs)
        p_ecc = p_sdc_by_size(ecc1, EventSdcCounts(ecc_sample, ecc_sdc, envs.n_environments))
        fit_ecc = mcu_fit(bits, p_ecc, SHARES, spec.fit_raw, acc.reuse_n)
        entry["ecc"] = {
            "outcomes": outcome_counts, "due_fit": round(due["fit"], 3),
            "sdc_fit": {k: round(v, 3) for k, v in fit_ecc["fit"].items()}, "cost": m.row(),
        }  # fmt: skip
        out["interleave"][interleave] = entry
    # which configuration meets each SIL (upper end of the SDC FIT interval)
    check = ECC_CHECK_BITS.get(name, 8 if image.word_bits > 32 else 6)
    area = round(check / image.word_bits * acc.storage_share[0], 3)
    out["sil"] = {
        "none": sil_level(out["interleave"][args.interleave[0]]["fit_mcu"]["ci_high"]),
        **{f"secded_I{i}": sil_level(e["ecc"]["sdc_fit"]["ci_high"]) for i, e in out["interleave"].items()},
        "secded_area_overhead": area, "check_bits": check, "sil_bounds": SIL_BOUNDS,
    }  # fmt: skip
    out["max_rss_gib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
    return out


def campaign(name: str, interleave: int, args) -> dict:
    """One mcu campaign through ``cefsim run`` (see the module docstring)."""
    import tempfile
    from pathlib import Path

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from scale import cefsim, estimate, prediction, run_child

    motions = args.motions or 32_768  # --motions: a smaller motion set, not its first motions
    spec = {
        "robot": "jaco2", "accelerator": name,
        "motion_set": {"poses": motions // 2, "motions": motions, "grid": 32, "seed": 1},
        "environments": {"densities": ["D2"], "count": args.count, "seed": 2}, "mode": "cef-aware",
        "fault_model": {"kind": "mcu", "sizes": {str(k): v for k, v in SHARES.items()}, "interleave": interleave},
    }  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="cef-mcu-") as tmp:
        work = Path(tmp)
        pred = prediction(estimate(spec, work))
        (work / "spec.json").write_text(json.dumps(spec))
        load_before = os.getloadavg()
        run = run_child(cefsim("run", str(work / "spec.json"), "--out", str(work / "out"), "--no-cache"),
                        "cefsim run", work / "run.log", timeout=4 * 3600)  # fmt: skip
        if run["rc"] != 0:
            return {"accelerator": name, "interleave": interleave, "failed": (work / "run.log").read_text()[-2000:]}
        report = json.loads((work / "out" / "report.json").read_text())
    mcu = report["densities"]["D2"]["mcu"]
    ecc = mcu["ecc"]
    # bench/scale.py's run record (``--json``): the cost model's tests read these
    record = {"case": "campaign", "where": "in process", "robot": "jaco2", "grid": 32, "poses": motions // 2,
              "motions": motions, "accelerator": name, "densities": ["D2"], "count": args.count, "spec": spec,
              "wall": run["wall"], "cpu": run["cpu"], "procs": run["procs"], "status": "ok",
              "fi_runs": sum(d.get("fi_runs", 0) for d in report["densities"].values()), "pred": pred,
              "load": [load_before, os.getloadavg()]}  # fmt: skip
    return record, {
        "accelerator": name, "interleave": interleave,
        "wall_s": round(run["wall"], 1), "cpu_s": round(run["cpu"], 1),
        "peak_rss_gib": round(run["procs"][0]["peak"] / 2**30, 2),
        # the admitted peak (the sharded data path, as the campaign runs) and the former whole layout's
        "predicted": {"cpu_s": round(pred.get("cpu", 0.0), 1), "peak_gib": round(pred["peak"] / 2**30, 2),
                      "peak_whole_gib": round((pred.get("peak_whole") or 0) / 2**30, 2)},
        "load": [load_before, os.getloadavg()],
        "fit_single": mcu["single_bit"]["fit"], "fit_mcu": mcu["fit"], "fit_by_size": mcu["fit_by_size"],
        "sil_single": mcu["single_bit"]["sil"], "sil_mcu": mcu["sil"], "due_fit": mcu["due"]["fit"],
        "secded": {"interleave": ecc["without_interleaving"]["interleave"],
                   "sdc_fit_ci_high": ecc["without_interleaving"]["sdc_fit"]["ci_high"],
                   "due_fit": ecc["without_interleaving"]["due_fit"]},
        "secded_interleaved": {"interleave": ecc["with_interleaving"]["interleave"],
                               "due_fit": ecc["with_interleaving"]["due_fit"]},
        "cheapest_plan_per_sil": {
            b["sil_target"]: {"family": b["family"], "feasible": b["feasible"],
                              "area_overhead_percent": round(b["area_overhead_percent"], 3),
                              "fit_after": b["fit_after"]}
            for b in mcu["mitigation"]["best"]
        },
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--accelerators", nargs="+", default=["A2", "A4"])
    parser.add_argument("--interleave", nargs="+", type=int, default=[1, 2, 4])
    parser.add_argument("--motions", type=int, default=None, help="first N motions only (default all)")
    parser.add_argument("--sample", type=int, default=2000, help="Phase 1 rows measured per event size")
    parser.add_argument("--count", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3, help="Phase 1 calls of each kind; ratios of the fastest")
    parser.add_argument("--store", default="/tmp/cef-bench-store")
    parser.add_argument("--campaigns", action="store_true", help="also run the whole mcu campaign (cefsim run) per case")
    parser.add_argument("--campaigns-only", action="store_true", help="only the whole campaigns")
    parser.add_argument("--json", help="with --campaigns: write the campaigns' runs here in bench/scale.py's format")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args), default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
        return
    for name in [] if args.campaigns_only else args.accelerators:
        cmd = [sys.executable, __file__, "--worker", name, "--interleave", *map(str, args.interleave),
               "--sample", str(args.sample), "--count", str(args.count), "--store", args.store,
               "--repeat", str(args.repeat)]  # fmt: skip
        if args.motions is not None:
            cmd += ["--motions", str(args.motions)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode:
            print(done.stderr, file=sys.stderr)
            raise SystemExit(done.returncode)
        result = json.loads(done.stdout.strip().splitlines()[-1])
        print(json.dumps(result, indent=1), flush=True)
    if args.campaigns or args.campaigns_only:
        runs = []
        meta = {"argv": sys.argv[1:], "cores": os.cpu_count(), "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                         cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()}  # fmt: skip
        for name in args.accelerators:
            for interleave in args.interleave:
                record, summary = campaign(name, interleave, args)
                runs.append(record)
                print(json.dumps({"campaign": summary}, indent=1), flush=True)
                if args.json:  # rewritten after every campaign: a cut-off run keeps what it measured
                    with open(args.json, "w") as f:
                        json.dump({"meta": meta, "runs": runs}, f, indent=1)


if __name__ == "__main__":
    main()
