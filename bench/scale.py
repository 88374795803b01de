"""Scale benchmark (issue 10, "Must show"): Phase 1 and whole cef-aware campaigns at paper
scale, in process and through the service, with every process's peak RSS and CPU time,
seconds per 10⁶ fault sites and the cost model's prediction beside each measurement.

    PYTHONPATH=$PWD .venv/bin/python bench/scale.py --quick --accelerators A2,A4      # minutes
    PYTHONPATH=$PWD .venv/bin/python bench/scale.py --store ~/.cache/cef-scale --json scale.json   # paper scale, hours
    ... bench/scale.py --checkout /path/to/old/tree --json before.json; bench/scale.py --baseline before.json

A run whose process goes over ``--kill-rss`` (8 GiB) is killed and counted as failed (the
machine is shared; the target is 4 GiB). A campaign the service refuses at admission
(422: predicted over ``CEF_MEMORY_BUDGET`` per process of the sharded layout, or over
the CPU budget) shows as REFUSED; every paper-scale campaign is admitted today.

The system is driven only through its public entry points, so the benchmark measures
whatever the data path is underneath:

- in process: ``cefsim motion-set``, ``cefsim phase1``, ``cefsim run SPEC --out DIR
  --no-cache`` and ``cefsim estimate SPEC --layout sharded``, each a child process;
  CPU time (user + sys) and peak RSS of a child from ``os.wait4`` (its own rusage, not
  ``RUSAGE_CHILDREN`` summed over the benchmark), plus /proc sampling of any descendant;
- through the service: ``services.launcher.LocalService`` starts ``cef-api`` and one (or
  two) ``cef-worker`` on PostgreSQL + Redis with a fresh database per run (``--embedded``:
  SQLite database and broker instead); ``services.client.CefClient`` submits and waits.
  A sampler reads /proc/<pid>/stat and VmHWM of the API, each worker and each worker's
  pool children every 0.5 s: peak RSS per process, and CPU from submission to the end
  (PostgreSQL and Redis are shared servers and are not counted). Wall time is the
  service's own clock, ``created_at`` → ``finished_at``.

Cases (``--cases``, default all):

- ``phase1``:   ``cefsim phase1`` on the motion set (built once by ``cefsim motion-set``,
  kept in ``--store DIR`` across runs), for each robot × accelerator. The service has no
  Phase-1-only entry point: its Phase-1 seconds are in the ``service`` rows' step times
  (from the worker logs).
- ``campaign``: ``cefsim run``, cef-aware, one density (D2), ``--count`` environments.
- ``service``:  the same spec through one worker.
- ``workers``:  jaco2 × ``--workers-accelerator`` (A2) four densities (D1–D4) in process,
  through one worker and through two: targets 1 worker ≤ 1.2× in process, 2 workers
  ≥ 1.3× faster than 1.

Robots × grid: each of ``--robots`` at ``--grid``, plus jaco2 at ``--high-grid`` (paper
scale: jaco2, puma761, al5d at G = 32 and jaco2 at G = 64). A3 / A3_scaled motions that
need more than 2^8 octree nodes are refused by cefsim with the width they need; the run
is repeated once with that ``accelerator_options.address_bits`` (``--address-bits`` sets
one up front) and the width is shown.

Nothing is reused between measured runs except the motion sets of ``phase1`` (the
campaigns build theirs, as the service does with its fresh database). Targets are
printed at the end: every run completes with peak RSS ≤ 4 GiB per process, the service
ratios, the cost model within 2× of the measured CPU seconds and peak bytes, and with
``--baseline OLD.json`` (a previous ``--json``) jaco2 G = 32 seconds per fault site no
worse than before. The machine is shared: load averages are printed with the timings.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the checkout under test (--checkout)

REDIS = "redis://127.0.0.1:6379/14"
ACCELERATORS = ("A1", "A2", "A3", "A3_scaled", "A4")
WIDE = ("A3", "A3_scaled")  # accelerators with accelerator_options.address_bits
GIB = 2**30
TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")

# Targets (issue 10).
MEMORY_TARGET = 4 * GIB
ONE_WORKER_TARGET = 1.2    # 1 worker wall ≤ 1.2 × in process
TWO_WORKER_TARGET = 1.3    # 2 workers ≥ 1.3 × faster than 1
MODEL_TARGET = 2.0         # predicted within 2× of measured

NEEDS_BITS = re.compile(r"address_bits to (\d+) or more")


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def human(n: float | None) -> str:
    if n is None:
        return "-"
    if n >= GIB:
        return f"{n / GIB:.2f} GiB"
    return f"{n / 2**20:.0f} MiB"


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


# --- per-process measurement ----------------------------------------------------------


def _stat(pid: int) -> tuple[int, float] | None:
    """(ppid, user + sys seconds) of ``pid``."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2:].split()
    return int(rest[1]), (int(rest[11]) + int(rest[12])) / TICK


def _hwm(pid: int) -> int | None:
    """VmHWM (peak resident bytes) of ``pid``."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


class Sampler:
    """Peak RSS (VmHWM) and CPU seconds of some root processes and all their descendants,
    sampled every ``interval`` s from /proc. A descendant is labelled after its root
    (``worker-0`` → ``worker-0 pool``). With ``limit``, the first process seen over
    ``limit`` resident bytes is noted in ``over`` and ``on_over()`` is called (a watchdog
    for a shared machine: the benchmark kills the run)."""

    def __init__(self, roots: dict[int, str], interval: float = 0.5, limit: int | None = None, on_over=None):
        self.roots = dict(roots)
        self.interval = interval
        self.limit = limit
        self.on_over = on_over
        self.over: tuple[str, int] | None = None
        self.procs: dict[int, dict] = {}
        self.base: dict[int, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.scan()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.scan()

    def scan(self) -> None:
        table = {}
        for name in os.listdir("/proc"):
            if name.isdigit():
                st = _stat(int(name))
                if st:
                    table[int(name)] = st
        children: dict[int, list[int]] = {}
        for pid, (ppid, _) in table.items():
            children.setdefault(ppid, []).append(pid)
        with self._lock:
            todo = [(pid, label, 0) for pid, label in self.roots.items()]
            while todo:
                pid, label, depth = todo.pop()
                if pid not in table:
                    continue
                rec = self.procs.setdefault(pid, {"label": label, "pid": pid, "peak": 0, "cpu": 0.0})
                rec["cpu"] = table[pid][1]
                hwm = _hwm(pid)
                if hwm:
                    rec["peak"] = max(rec["peak"], hwm)
                    if self.limit and hwm > self.limit and self.over is None:
                        self.over = (label, hwm)
                        if self.on_over:
                            self.on_over()
                child = f"{self.roots.get(pid, label)} pool" if depth == 0 else f"{label}+"
                todo.extend((c, child, depth + 1) for c in children.get(pid, ()))

    def baseline(self) -> None:
        """CPU counted from now on (processes seen later count from 0)."""
        self.scan()
        with self._lock:
            self.base = {pid: rec["cpu"] for pid, rec in self.procs.items()}

    def stop(self) -> list[dict]:
        self._stop.set()
        self._thread.join()
        self.scan()
        with self._lock:
            return [{**rec, "cpu": rec["cpu"] - self.base.get(pid, 0.0)} for pid, rec in sorted(self.procs.items())]


def _kill_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def run_child(cmd: list[str], label: str, log: Path, timeout: float, limit: int | None = None) -> dict:
    """Run ``cmd``; wall, CPU (user + sys, its own rusage) and peak RSS of the child, and
    the peaks of any descendants. stdout and stderr go to ``log``. Killed after
    ``timeout`` s or when a process of it goes over ``limit`` bytes resident."""
    with open(log, "wb") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=child_env(), start_new_session=True)
        sampler = Sampler({proc.pid: label}, interval=0.25, limit=limit, on_over=lambda: _kill_group(proc.pid))
        timer = threading.Timer(timeout, lambda: _kill_group(proc.pid))
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
    procs = [p for p in sampler.stop() if p["pid"] != proc.pid]
    procs.insert(0, {"label": label, "pid": proc.pid, "peak": usage.ru_maxrss * 1024,
                     "cpu": usage.ru_utime + usage.ru_stime})
    why = ""
    if sampler.over:
        why = f" (killed by the benchmark: {sampler.over[0]} over {human(limit)} resident, --kill-rss)"
    elif wall >= timeout:
        why = f" (killed by the benchmark after {timeout:.0f} s, --timeout)"
    return {"rc": proc.returncode, "wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "procs": procs, "why": why}


def cefsim(*args: str) -> list[str]:
    return [sys.executable, "-m", "cefsim.cli", "-q", *args]


def tail(path: Path, n: int = 6) -> str:
    try:
        lines = [line for line in path.read_text(errors="replace").strip().splitlines()
                 if line.strip() and not line.startswith("pybullet build time")]
    except OSError:
        return ""
    return " | ".join(lines[-n:])


# --- specs and the cost model -----------------------------------------------------------


def spec_of(robot: str, grid: int, acc: str, args, densities: list[str], bits: int | None) -> dict:
    spec = {
        "robot": robot,
        "accelerator": acc,
        "motion_set": {"poses": args.poses, "motions": args.motions, "grid": grid, "seed": 1},
        "environments": {"densities": densities, "count": args.count, "seed": 2},
        "mode": "cef-aware",
    }
    if args.margin:
        spec["margin"] = args.margin
    if bits and acc in WIDE:
        spec["accelerator_options"] = {"address_bits": bits}
    return spec


def estimate(spec: dict, work: Path) -> dict | None:
    """``cefsim estimate SPEC --layout sharded`` (JSON), None if it fails."""
    path = work / f"estimate-{secrets.token_hex(4)}.json"
    path.write_text(json.dumps(spec))
    out = subprocess.run([*cefsim("estimate", str(path), "--layout", "sharded")], capture_output=True, text=True,
                         env=child_env())
    path.unlink()
    if out.returncode != 0:
        print(f"    estimate failed: {out.stderr.strip()[-300:]}", flush=True)
        return None
    return json.loads(out.stdout)


def prediction(est: dict | None, steps: tuple[str, ...] | None = None) -> dict:
    """Predicted CPU seconds (the given steps, or the whole campaign) and peak bytes per
    process (sharded layout; the whole-campaign-in-one-process peak beside it)."""
    if not est:
        return {}
    cpu = est["cpu_seconds"] if steps is None else sum(est["cpu_by_step"].get(s, 0.0) for s in steps)
    return {"cpu": cpu, "peak": est["peak_bytes"], "peak_whole": est.get("peak_bytes_whole"),
            "fault_sites": est["fault_sites"], "fi_runs": est["fi_runs"]}


# --- the service ----------------------------------------------------------------------


def through_service(spec: dict, workers: int, args, work: Path) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from service import fresh_backend, step_totals  # bench/service.py: a database and queue of its own

    from services.client import CefClient
    from services.client.api import FINAL, CefError
    from services.launcher import LocalService

    tmp = Path(tempfile.mkdtemp(prefix="svc-", dir=work))
    try:
        with fresh_backend(args.embedded, tmp) as env:
            env.update(args.service_env)
            with LocalService(env, workers=workers, log_dir=tmp / "logs") as service, \
                    CefClient(service.url, data_dir=env["CEF_DATA_DIR"]) as client:
                roots = {service.api.pid: "api"}
                roots.update({w.pid: f"worker-{i}" for i, w in enumerate(service.workers)})
                limit = args.kill_rss or None
                sampler = Sampler(roots, interval=0.5, limit=limit,
                                  on_over=lambda: [_kill_group(p.pid) for p in service.workers])
                sampler.baseline()
                t0 = time.perf_counter()
                try:
                    campaign_id = client.submit(spec)["id"]
                except CefError as exc:
                    sampler.stop()
                    return {"status": "refused", "error": f"{exc.status}: {exc.detail}", "wall": None, "cpu": None,
                            "procs": []}
                why = ""
                while True:
                    status = client.status(campaign_id)
                    if status["status"] in FINAL:
                        break
                    if sampler.over:
                        why = f"killed by the benchmark: {sampler.over[0]} over {human(limit)} resident (--kill-rss)"
                        break
                    if time.perf_counter() - t0 > args.timeout:
                        why = f"still {status['status']} after {args.timeout:.0f} s (--timeout)"
                        break
                    time.sleep(0.5)
                seen = time.perf_counter() - t0
                report = client.report(campaign_id) if status["status"] == "succeeded" else None
                procs = sampler.stop()
            steps = step_totals(tmp / "logs")
        rec = {"procs": procs, "cpu": sum(p["cpu"] for p in procs), "steps": steps, "seen": seen}
        if status["status"] != "succeeded":
            return {**rec, "status": "failed", "error": why or f"{status['status']}: {status.get('error')}", "wall": None}
        rec["wall"] = (datetime.fromisoformat(status["finished_at"])
                       - datetime.fromisoformat(status["created_at"])).total_seconds()
        rec.update(status="ok", fault_sites=report["fault_sites"],
                   fi_runs=sum(d.get("fi_runs", 0) for d in report["densities"].values()))
        return rec
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- cases ----------------------------------------------------------------------------


class Bench:
    def __init__(self, args):
        self.args = args
        self.work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="cef-scale-"))
        self.work.mkdir(parents=True, exist_ok=True)
        self.store = Path(args.store) if args.store else self.work / "store"
        self.store.mkdir(parents=True, exist_ok=True)
        self.runs: list[dict] = []
        self.bits: dict[tuple, int] = {}  # (robot, grid, acc) → address width that fits

    def record(self, rec: dict) -> dict:
        rec["load_end"] = load()
        self.runs.append(rec)
        show_run(rec)
        if self.args.json:  # after every run: a long benchmark keeps what it measured
            write_json(self.args.json, self.args, self.runs, None)
        return rec

    def base(self, case: str, where: str, robot: str, grid: int, acc: str, densities: list[str]) -> dict:
        return {"case": case, "where": where, "robot": robot, "grid": grid, "poses": self.args.poses,
                "motions": self.args.motions, "accelerator": acc, "densities": densities,
                "count": self.args.count if case != "phase1" else None, "load_start": load()}

    def width(self, robot: str, grid: int, acc: str) -> int | None:
        return self.bits.get((robot, grid, acc), self.args.address_bits if acc in WIDE else None)

    def learn_width(self, robot: str, grid: int, acc: str, text: str) -> bool:
        """Remember the address width an A3 refusal names; True if there is one to retry with."""
        m = NEEDS_BITS.search(text or "")
        if acc not in WIDE or not m or self.bits.get((robot, grid, acc)) == int(m.group(1)):
            return False
        self.bits[(robot, grid, acc)] = int(m.group(1))
        print(f"    {acc} needs address_bits {m.group(1)}: running again with it", flush=True)
        return True

    def motion_set(self, robot: str, grid: int) -> Path | None:
        a = self.args
        path = self.store / f"motion_set-{robot}-P{a.poses}-M{a.motions}-G{grid}-s1.npz"
        if path.exists():
            return path
        rec = self.base("motion-set", "in process", robot, grid, "-", [])
        log = self.work / f"motion-set-{robot}-{grid}.log"
        tmp = path.with_name(f".{path.name}.{os.getpid()}.npz")
        cmd = cefsim("motion-set", "--robot", robot, "--poses", str(a.poses), "--motions", str(a.motions),
                     "--grid", str(grid), "--seed", "1", "--out", str(tmp))
        r = run_child(cmd, "cefsim motion-set", log, a.timeout, a.kill_rss or None)
        rec.update(wall=r["wall"], cpu=r["cpu"], procs=r["procs"])
        if r["rc"] != 0:
            self.record({**rec, "status": "failed", "error": f"exit {r['rc']}: {tail(log)}"})
            return None
        os.replace(tmp, path)
        est = estimate(spec_of(robot, grid, "A2", a, ["D2"], None), self.work)
        pred = prediction(est, ("motion_set",))
        pred.pop("peak", None)  # the model's peak is a campaign step's, not the sweep's
        self.record({**rec, "status": "ok", "pred": pred})
        return path

    def phase1(self, robot: str, grid: int, acc: str) -> None:
        ms = self.motion_set(robot, grid)
        if ms is None:
            return
        while True:
            bits = self.width(robot, grid, acc)
            rec = self.base("phase1", "in process", robot, grid, acc, [])
            rec["address_bits"] = bits
            out = Path(tempfile.mkdtemp(prefix="phase1-", dir=self.work))
            log = self.work / f"phase1-{robot}-{grid}-{acc}-a{bits}.log"
            cmd = cefsim("phase1", "--motion-set", str(ms), "--accelerator", acc, "--out", str(out))
            if bits and acc in WIDE:
                cmd += ["--address-bits", str(bits)]
            r = run_child(cmd, "cefsim phase1", log, self.args.timeout, self.args.kill_rss or None)
            rec.update(wall=r["wall"], cpu=r["cpu"], procs=r["procs"])
            doc = out / f"phase1-{acc}.json"
            if r["rc"] == 0 and doc.exists():
                rec.update(status="ok", fault_sites=json.loads(doc.read_text())["fault_sites"])
            else:
                rec.update(status="failed", error=f"exit {r['rc']}{r['why']}: {tail(log)}")
            shutil.rmtree(out, ignore_errors=True)
            if rec["status"] == "failed" and self.learn_width(robot, grid, acc, log.read_text(errors="replace")):
                continue
            est = estimate(spec_of(robot, grid, acc, self.args, ["D2"], bits), self.work)
            rec["pred"] = prediction(est, ("image", "phase1"))
            self.record(rec)
            return

    def tiny(self, acc: str, case: str) -> dict:
        """A tiny ``cefsim run`` (al5d, 32 poses, 48 motions, G = 8, 8 environments)."""
        tiny = {"robot": "al5d", "accelerator": acc, "motion_set": {"poses": 32, "motions": 48, "grid": 8, "seed": 1},
                "environments": {"densities": ["D2"], "count": 8, "seed": 2}, "mode": "cef-aware"}
        rec = {"case": case, "where": "in process", "robot": "al5d", "grid": 8, "poses": 32, "motions": 48,
               "accelerator": acc, "densities": ["D2"], "count": 8, "load_start": load()}
        out = Path(tempfile.mkdtemp(prefix="tiny-", dir=self.work))
        (out / "spec.json").write_text(json.dumps(tiny))
        log = self.work / f"{case}-{acc}.log"
        r = run_child(cefsim("run", str(out / "spec.json"), "--out", str(out / "bundle"), "--no-cache"), "cefsim run", log,
                      self.args.timeout, self.args.kill_rss or None)
        shutil.rmtree(out, ignore_errors=True)
        rec.update(wall=r["wall"], cpu=r["cpu"], procs=r["procs"], status="ok" if r["rc"] == 0 else "failed")
        if r["rc"]:
            rec["error"] = f"exit {r['rc']}: {tail(log)}"
        return self.record(rec)

    def warm_up(self, accelerators: list[str]) -> None:
        """One tiny campaign per accelerator first, so numba's on-disk cache holds every
        kernel before anything is measured (a fresh checkout compiles them, ~5-15 s each;
        the workers share that cache). Then the tiny A2 campaign again, warm: what a
        ``cefsim`` child costs before any real work (interpreter, imports, cache loads);
        the in-process figures include it, the service's workers paid it when they started."""
        for acc in accelerators:
            self.tiny(acc, "warm-up")
        self.tiny("A2", "startup")

    def in_process(self, robot: str, grid: int, acc: str, densities: list[str], case: str) -> dict:
        while True:
            bits = self.width(robot, grid, acc)
            spec = spec_of(robot, grid, acc, self.args, densities, bits)
            rec = self.base(case, "in process", robot, grid, acc, densities)
            rec["address_bits"] = bits
            out = Path(tempfile.mkdtemp(prefix="run-", dir=self.work))
            spec_path = out.with_suffix(".json")
            spec_path.write_text(json.dumps(spec))
            log = self.work / f"run-{robot}-{grid}-{acc}-{len(densities)}-a{bits}.log"
            r = run_child(cefsim("run", str(spec_path), "--out", str(out / "bundle"), "--no-cache"), "cefsim run", log,
                          self.args.timeout, self.args.kill_rss or None)
            rec.update(wall=r["wall"], cpu=r["cpu"], procs=r["procs"])
            report = out / "bundle" / "report.json"
            if r["rc"] == 0 and report.exists():
                doc = json.loads(report.read_text())
                rec.update(status="ok", fault_sites=doc["fault_sites"],
                           fi_runs=sum(d.get("fi_runs", 0) for d in doc["densities"].values()))
            else:
                rec.update(status="failed", error=f"exit {r['rc']}{r['why']}: {tail(log)}")
            shutil.rmtree(out, ignore_errors=True)
            spec_path.unlink()
            if rec["status"] == "failed" and self.learn_width(robot, grid, acc, log.read_text(errors="replace")):
                continue
            rec["pred"] = prediction(estimate(spec, self.work))
            rec["spec"] = spec  # what bench/calibrate_cost.py --rescale-phase* prices again
            return self.record(rec)

    def service(self, robot: str, grid: int, acc: str, densities: list[str], case: str, workers: int) -> dict:
        while True:
            bits = self.width(robot, grid, acc)
            spec = spec_of(robot, grid, acc, self.args, densities, bits)
            rec = self.base(case, f"{workers} worker{'s' if workers > 1 else ''}", robot, grid, acc, densities)
            rec["address_bits"] = bits
            try:
                rec.update(through_service(spec, workers, self.args, self.work))
            except Exception as exc:  # a service that does not start is a failed run, not a crash
                rec.update(status="failed", error=f"{type(exc).__name__}: {exc}", wall=None, cpu=None, procs=[])
            if rec["status"] != "ok" and self.learn_width(robot, grid, acc, rec.get("error", "")):
                continue
            rec["pred"] = prediction(estimate(spec, self.work))
            rec["spec"] = spec  # what bench/calibrate_cost.py --rescale-phase* prices again
            return self.record(rec)


# --- output ---------------------------------------------------------------------------


def per_msite(seconds: float | None, sites: int | None) -> float | None:
    return seconds / (sites / 1e6) if seconds is not None and sites else None


def peak_of(rec: dict) -> int | None:
    return max((p["peak"] for p in rec.get("procs", [])), default=None)


def fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def ratio(measured: float | None, predicted: float | None) -> float | None:
    return measured / predicted if measured is not None and predicted else None


def show_run(rec: dict) -> None:
    name = f"{rec['case']:10} {rec['where']:11} {rec['robot']:8} G={rec['grid']:<3} {rec['accelerator']:9}"
    if rec.get("address_bits") and rec["accelerator"] in WIDE:
        name += f" a={rec['address_bits']}"
    if rec["status"] != "ok":
        print(f"  {name} {rec['status'].upper()}: {rec.get('error', '')[:400]}  (load {rec['load_start']} → {rec['load_end']})",
              flush=True)
        if rec.get("procs"):
            print("      processes: " + ", ".join(f"{p['label']} {human(p['peak'])} {p['cpu']:.1f} cpu s"
                                                  for p in rec["procs"]), flush=True)
        return
    pred = rec.get("pred", {})
    print(f"  {name} wall {fmt(rec['wall'])} s  cpu {fmt(rec['cpu'])} s (pred {fmt(pred.get('cpu'))})  "
          f"peak {human(peak_of(rec))} (pred {human(pred.get('peak'))})  "
          f"sites {rec.get('fault_sites', 0):,}  load {rec['load_start']} → {rec['load_end']}", flush=True)
    print("      processes: " + ", ".join(f"{p['label']} {human(p['peak'])} {p['cpu']:.1f} cpu s" for p in rec["procs"]),
          flush=True)
    if rec.get("steps"):
        print("      worker steps (s/steps/peak GiB): " + ", ".join(
            f"{k} {v[0]:.1f}/{v[1]}/{v[2] / 2**30:.2f}" for k, v in rec["steps"].items()),
              flush=True)


def table(runs: list[dict]) -> list[str]:
    head = (f"{'case':10} {'where':10} {'robot':8} {'G':>3} {'acc':9} {'wall s':>8} {'cpu s':>8} {'peak RSS':>9} "
            f"{'fault sites':>14} {'wall/Msite':>10} {'cpu/Msite':>9} {'pred cpu':>8} {'cpu m/p':>7} "
            f"{'pred peak':>9} {'peak m/p':>8} {'load':>14}")
    lines = [head, "-" * len(head)]
    for r in runs:
        acc = r["accelerator"] + (f"/{r['address_bits']}" if r.get("address_bits") and r["accelerator"] in WIDE else "")
        if r["status"] != "ok":
            lines.append(f"{r['case']:10} {r['where']:10} {r['robot']:8} {r['grid']:>3} {acc:9} {r['status'].upper()}: "
                         f"{r.get('error', '')[:90]}")
            continue
        p = r.get("pred", {})
        sites = r.get("fault_sites")
        lines.append(
            f"{r['case']:10} {r['where']:10} {r['robot']:8} {r['grid']:>3} {acc:9} {fmt(r['wall']):>8} {fmt(r['cpu']):>8} "
            f"{human(peak_of(r)):>9} {(f'{sites:,}' if sites else '-'):>14} {fmt(per_msite(r['wall'], sites), '.3f'):>10} "
            f"{fmt(per_msite(r['cpu'], sites), '.3f'):>9} {fmt(p.get('cpu')):>8} {fmt(ratio(r['cpu'], p.get('cpu')), '.2f'):>7} "
            f"{human(p.get('peak')):>9} {fmt(ratio(peak_of(r), p.get('peak')), '.2f'):>8} {r['load_end']:>14}")
    return lines


def run_key(r: dict) -> tuple:
    return (r["case"], r["where"], r["robot"], r["grid"], r["poses"], r["motions"], r["accelerator"],
            tuple(r["densities"]), r.get("count"))


def targets(runs: list[dict], baseline: list[dict] | None, noise: float) -> list[dict]:
    out = []

    def add(name, value, target, met, detail=""):
        out.append({"target": name, "value": value, "goal": target, "met": met, "detail": detail})

    measured = runs
    bad = [r for r in measured if r["status"] != "ok"]
    add("every run completes", f"{len(measured) - len(bad)}/{len(measured)}", "all", not bad,
        "; ".join(f"{r['case']} {r['where']} {r['robot']} G={r['grid']} {r['accelerator']}: {r['status']}" for r in bad))
    peaks = [(p["peak"], r, p) for r in measured for p in r.get("procs", [])]
    if peaks:
        top, r, p = max(peaks, key=lambda t: t[0])
        over = [(r2, p2) for pk, r2, p2 in peaks if pk > MEMORY_TARGET]
        add("peak RSS per process", human(top), "≤ 4 GiB", not over,
            f"largest: {p['label']} of {r['case']} {r['where']} {r['robot']} G={r['grid']} {r['accelerator']}"
            + (f"; over: {len(over)} processes" if over else ""))
    start = next((r for r in runs if r["case"] == "startup" and r["status"] == "ok"), None)
    w = {r["where"]: r for r in runs if r["case"] == "workers" and r["status"] == "ok"}
    if "in process" in w and "1 worker" in w:
        x = w["1 worker"]["wall"] / w["in process"]["wall"]
        net = ""
        if start and w["in process"]["wall"] > start["wall"]:
            net = (f"; {w['1 worker']['wall'] / (w['in process']['wall'] - start['wall']):.2f}x without the in-process "
                   f"child's start-up ({start['wall']:.1f} s, which a worker pays when it starts)")
        add("workers: 1 worker / in process (wall)", f"{x:.2f}x", f"≤ {ONE_WORKER_TARGET}x", x <= ONE_WORKER_TARGET,
            f"{w['1 worker']['wall']:.1f} s vs {w['in process']['wall']:.1f} s{net}")
    if "1 worker" in w and "2 workers" in w:
        x = w["1 worker"]["wall"] / w["2 workers"]["wall"]
        add("workers: 2 workers faster than 1", f"{x:.2f}x", f"≥ {TWO_WORKER_TARGET}x", x >= TWO_WORKER_TARGET,
            f"{w['1 worker']['wall']:.1f} s vs {w['2 workers']['wall']:.1f} s")
    for what, get in (("CPU seconds", lambda r: (r["cpu"], r.get("pred", {}).get("cpu"))),
                      ("peak bytes", lambda r: (peak_of(r), r.get("pred", {}).get("peak")))):
        pairs = [(ratio(*get(r)), r) for r in runs
                 if r["status"] == "ok" and r["case"] not in ("startup", "warm-up") and ratio(*get(r))]
        if pairs:
            off = [(x, r) for x, r in pairs if not (1 / MODEL_TARGET <= x <= MODEL_TARGET)]
            worst = max(pairs, key=lambda t: abs(math.log(t[0])))
            detail = (f"{len(pairs) - len(off)}/{len(pairs)} within; worst {worst[0]:.2f} ({worst[1]['case']} "
                      f"{worst[1]['where']} {worst[1]['robot']} G={worst[1]['grid']} {worst[1]['accelerator']})")
            if what == "CPU seconds" and start:
                net = [ratio(r["cpu"] - start["cpu"], r.get("pred", {}).get("cpu")) if r["where"] == "in process" else x
                       for x, r in pairs if r["case"] in ("campaign", "service", "workers")]
                net = [x for x in net if x and x > 0]
                if net:
                    detail += (f"; campaigns only, with a cefsim run child's start-up ({start['cpu']:.1f} cpu s) taken off "
                               f"the in-process ones: "
                               f"{min(net):.2f}–{max(net):.2f}, "
                               f"{sum(1 / MODEL_TARGET <= x <= MODEL_TARGET for x in net)}/{len(net)} within")
            if what == "CPU seconds" and start:
                long = [x for x, r in pairs if r.get("pred", {}).get("cpu", 0) >= 10 * start["cpu"]]
                detail += (f"; runs predicted ≥ 10× a child's start-up ({10 * start['cpu']:.0f} cpu s): "
                           + (f"{sum(1 / MODEL_TARGET <= x <= MODEL_TARGET for x in long)}/{len(long)} within"
                              if long else "none (fixed per-process costs dominate these sizes)"))
            add(f"cost model {what}: measured / predicted", f"{min(x for x, _ in pairs):.2f}–{max(x for x, _ in pairs):.2f}",
                "0.5–2", not off, detail)
    if baseline:
        old = {run_key(r): r for r in baseline if r.get("status") == "ok"}
        pairs = []
        for r in runs:
            o = old.get(run_key(r))
            if r["status"] == "ok" and o and r["robot"] == "jaco2" and r["grid"] == 32 and r.get("fault_sites"):
                pairs.append((per_msite(r["wall"], r["fault_sites"]) / per_msite(o["wall"], o["fault_sites"]),
                              per_msite(r["cpu"], r["fault_sites"]) / per_msite(o["cpu"], o["fault_sites"]), r))
        if pairs:
            worst = max(pairs, key=lambda t: t[0])
            add("jaco2 G=32 wall s per fault site vs baseline", f"≤ {worst[0]:.2f}x", f"≤ 1 (+{noise:.0%} noise)",
                worst[0] <= 1 + noise, f"{len(pairs)} matching run(s); worst {worst[2]['case']} {worst[2]['where']} "
                f"{worst[2]['accelerator']}; cpu s per fault site {min(t[1] for t in pairs):.2f}–"
                f"{max(t[1] for t in pairs):.2f}x the baseline's")
    # Linearity in fault sites: CPU s per 10⁶ sites of the same case and accelerator across sizes.
    groups: dict[tuple, list] = {}
    for r in runs:
        if r["status"] == "ok" and r.get("fault_sites") and r["case"] in ("phase1", "campaign", "service"):
            groups.setdefault((r["case"], r["where"], r["accelerator"]), []).append(per_msite(r["cpu"], r["fault_sites"]))
    spread = [f"{c}/{a} {min(v):.2f}–{max(v):.2f}" for (c, _w, a), v in groups.items() if len(v) > 1]
    if spread:
        add("cpu s per 10^6 sites across sizes (linear in sites)", "see detail", "info", None, "; ".join(spread))
    return out


def show_targets(rows: list[dict]) -> list[str]:
    lines = [f"{'target':52} {'value':>14} {'goal':>16}  met", "-" * 90]
    for t in rows:
        met = "info" if t["met"] is None else ("yes" if t["met"] else "NO")
        lines.append(f"{t['target']:52} {t['value']:>14} {t['goal']:>16}  {met}")
        if t["detail"]:
            lines.append(f"    {t['detail']}")
    return lines


def write_json(path: str, args, runs: list[dict], target_rows: list[dict] | None) -> None:
    meta = {"argv": sys.argv[1:], "cores": os.cpu_count(), "load_end": load(), "time": datetime.now().isoformat(),
            "poses": args.poses, "motions": args.motions, "count": args.count}
    try:
        meta["commit"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                        text=True).stdout.strip()
    except OSError:
        pass
    Path(path).write_text(json.dumps({"meta": meta, "runs": runs, "targets": target_rows}, indent=1, default=str) + "\n")


# --- main -----------------------------------------------------------------------------


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="1,024 poses, 2,048 motions, G=16 (jaco2 also at G=32), 200 environments (minutes)")
    p.add_argument("--robots", default="jaco2,puma761,al5d")
    p.add_argument("--accelerators", default=",".join(ACCELERATORS))
    p.add_argument("--grid", type=int, help="grid of every robot (default 32; --quick 16)")
    p.add_argument("--high-grid", type=int, help="jaco2 also at this grid (default 64; --quick 32; 0: no)")
    p.add_argument("--poses", type=int, help="default 16,384 (--quick 1,024)")
    p.add_argument("--motions", type=int, help="default 32,768 (--quick 2,048)")
    p.add_argument("--count", type=int, help="environments per density (default 10,000; --quick 200)")
    p.add_argument("--cases", default="phase1,campaign,service,workers", help="phase1,campaign,service,workers")
    p.add_argument("--workers-accelerator", default="A2", help="accelerator of the four-density workers case")
    p.add_argument("--margin", choices=("relative", "absolute"),
                   help="the campaigns' error margin (default: the spec's, relative: Phase 2 in rounds)")
    p.add_argument("--address-bits", type=int, help="A3/A3_scaled address width to start with (default: cefsim's; "
                                                    "a refusal naming a wider one is retried with it)")
    p.add_argument("--store", help="folder keeping motion sets across runs (default: a temporary one)")
    p.add_argument("--work", help="scratch folder (default: a temporary one, removed at the end)")
    p.add_argument("--json", help="write machine-readable results here (rewritten after every run)")
    p.add_argument("--baseline", help="a previous --json: compare jaco2 G=32 seconds per fault site")
    p.add_argument("--checkout", help="the cefsim checkout to measure (default: this benchmark's), e.g. today's code "
                                      "for a --json to compare a rewrite with (--baseline)")
    p.add_argument("--noise", type=float, default=0.10, help="allowance of the baseline comparison (default 0.10)")
    p.add_argument("--timeout", type=float, help="seconds per run (default 4 h; --quick 20 min)")
    p.add_argument("--kill-rss", type=float, default=8.0,
                   help="GiB: kill a run when one of its processes goes over this resident size (default 8, twice the "
                        "target; the machine is shared and cefsim run holds whole campaigns today; 0: never)")
    p.add_argument("--embedded", action="store_true", help="service on SQLite database + broker instead of PostgreSQL + Redis")
    p.add_argument("--service-env", action="append", default=[], metavar="CEF_X=V",
                   help="extra setting for the service processes (repeatable)")
    args = p.parse_args(argv)
    quick = dict(grid=16, high_grid=32, poses=1024, motions=2048, count=200, timeout=1200.0)
    paper = dict(grid=32, high_grid=64, poses=16384, motions=32768, count=10_000, timeout=4 * 3600.0)
    for k, v in (quick if args.quick else paper).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    args.robots = [r for r in args.robots.split(",") if r]
    args.accelerators = [a for a in args.accelerators.split(",") if a]
    args.cases = [c for c in args.cases.split(",") if c]
    unknown = set(args.cases) - {"phase1", "campaign", "service", "workers"}
    if unknown or set(args.accelerators) - set(ACCELERATORS):
        p.error(f"unknown cases or accelerators: {sorted(unknown | (set(args.accelerators) - set(ACCELERATORS)))}")
    args.service_env = dict(kv.split("=", 1) for kv in args.service_env)
    args.kill_rss = int(args.kill_rss * GIB)
    return args


def main(argv=None) -> int:
    global ROOT
    args = parse_args(argv)
    if args.checkout:
        ROOT = Path(args.checkout).resolve()
    sys.path.insert(0, str(ROOT))  # services.launcher and the client of the code under test
    bench = Bench(args)
    configs = [(robot, args.grid) for robot in args.robots]
    if args.high_grid and args.high_grid != args.grid and "jaco2" in args.robots:
        configs.append(("jaco2", args.high_grid))
    backend = "embedded SQLite" if args.embedded else "PostgreSQL + Redis, a fresh database per run"
    print(f"scale bench: {args.poses:,} poses, {args.motions:,} motions, {args.count:,} environments; "
          f"robots × grid {', '.join(f'{r} G={g}' for r, g in configs)}; accelerators {' '.join(args.accelerators)}; "
          f"cases {','.join(args.cases)}; service on {backend}", flush=True)
    print(f"{os.cpu_count()} cores, load average {load()} (1/5/15 min; a shared machine makes timings noisy); "
          f"work {bench.work}, store {bench.store}; code {ROOT}", flush=True)
    t0 = time.perf_counter()
    try:
        accs = list(dict.fromkeys(args.accelerators + ([args.workers_accelerator] if "workers" in args.cases else [])))
        bench.warm_up(accs)
        for robot, grid in configs:
            for acc in args.accelerators:
                if "phase1" in args.cases:
                    bench.phase1(robot, grid, acc)
                if "campaign" in args.cases:
                    bench.in_process(robot, grid, acc, ["D2"], "campaign")
                if "service" in args.cases:
                    bench.service(robot, grid, acc, ["D2"], "service", 1)
        if "workers" in args.cases:
            four = ["D1", "D2", "D3", "D4"]
            acc, grid = args.workers_accelerator, args.grid
            bench.in_process("jaco2", grid, acc, four, "workers")
            bench.service("jaco2", grid, acc, four, "workers", 1)
            bench.service("jaco2", grid, acc, four, "workers", 2)
    finally:
        if not args.work:
            shutil.rmtree(bench.work, ignore_errors=True)
    baseline = json.loads(Path(args.baseline).read_text())["runs"] if args.baseline else None
    rows = targets(bench.runs, baseline, args.noise)
    print(f"\nresults ({time.perf_counter() - t0:.0f} s in all; wall = the child's, or the service's "
          f"created→finished; cpu = user+sys of its processes; peak = the largest process's; "
          f"pred = cefsim estimate --layout sharded; m/p = measured/predicted; load 1/5/15 min at the end of the run)")
    print("\n".join(table(bench.runs)))
    print(f"\ntargets (load average now {load()})")
    print("\n".join(show_targets(rows)))
    if args.json:
        write_json(args.json, args, bench.runs, rows)
        print(f"\nJSON: {args.json}")
    return 0 if all(t["met"] is not False for t in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
