"""Fuzz robot uploads (URDF, OBJ, STL, zip; tests/cefsim/upload_strategies.py) and print
counts: how many were accepted, refused (422, by field), raised anything else (a 5xx),
ran over the time limit, or ran out of memory.

    PYTHONPATH=. .venv/bin/python bench/fuzz_uploads.py [--examples 2000] [--through-child 40]

The examples run in one worker process under the limits of the child that checks an
upload (``RLIMIT_AS`` = ``CEF_UPLOAD_MEMORY_BYTES``; each example timed against
``CEF_UPLOAD_CPU_SECONDS``), calling what that child calls
(``services.robots.sandbox.inspect_upload``). ``--through-child K`` then sends K more
through the real child (``check_upload``: process start, limits, JSON answer) as the API
does. Exit status 1 if any example raised, hung or ran out of memory.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _worker(examples: int, seed: int, limit_s: float) -> dict:
    from hypothesis import HealthCheck, Phase, given, seed as hseed, settings

    from tests.cefsim.upload_strategies import outcome, uploads

    counts: collections.Counter = collections.Counter()
    slowest = [0.0]
    errors: list[str] = []

    @hseed(seed)
    @settings(max_examples=examples, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(uploads())
    def run(upload):
        filename, data = upload
        kind = "urdf" if filename.endswith(".urdf") else "zip"
        t = time.monotonic()
        try:
            result = outcome(filename, data)
        except MemoryError:
            result = "over_memory"
        except Exception as exc:  # the API would answer 500
            result = "error"
            if len(errors) < 10:
                errors.append(f"{type(exc).__name__}: {str(exc)[:200]}")
        seconds = time.monotonic() - t
        slowest[0] = max(slowest[0], seconds)
        if seconds > limit_s:
            counts["over_time"] += 1
        counts["examples"] += 1
        counts[f"{kind}:{result.split(':')[0]}"] += 1
        counts[result] += 1

    run()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"counts": dict(sorted(counts.items())), "slowest_s": round(slowest[0], 3), "peak_rss_bytes": rss,
            "errors": errors}


def _through_child(n: int, seed: int) -> dict:
    from hypothesis import HealthCheck, Phase, given, seed as hseed, settings

    from cefsim.errors import ParameterError
    from services.config import get_settings
    from services.robots.sandbox import check_upload
    from tests.cefsim.upload_strategies import uploads

    s = get_settings()
    counts: collections.Counter = collections.Counter()
    slowest = [0.0]

    @hseed(seed + 1)
    @settings(max_examples=n, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(uploads())
    def run(upload):
        t = time.monotonic()
        try:
            check_upload(*upload, None, memory=s.upload_memory_bytes, cpu=s.upload_cpu_seconds, wall=s.upload_wall_seconds)
            counts["201"] += 1
        except ParameterError:
            counts["422"] += 1
        except Exception:
            counts["500"] += 1
        slowest[0] = max(slowest[0], time.monotonic() - t)
        counts["examples"] += 1

    run()
    return {"counts": dict(sorted(counts.items())), "slowest_s": round(slowest[0], 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000)
    parser.add_argument("--through-child", type=int, default=40)
    parser.add_argument("--seed", type=int, default=29)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from services.config import get_settings

    s = get_settings()
    if args.worker:
        resource.setrlimit(resource.RLIMIT_AS, (s.upload_memory_bytes, s.upload_memory_bytes))
        print(json.dumps(_worker(args.examples, args.seed, s.upload_cpu_seconds)))
        return 0
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    t = time.monotonic()
    done = subprocess.run([sys.executable, __file__, "--worker", "--examples", str(args.examples), "--seed", str(args.seed)],
                          capture_output=True, text=True, env=env)
    if done.returncode != 0:
        print(f"worker died: status {done.returncode}\n{done.stderr[-3000:]}")
        return 1
    report = json.loads(done.stdout.strip().splitlines()[-1])
    report["wall_s"] = round(time.monotonic() - t, 1)
    report["limits"] = {"memory_bytes": s.upload_memory_bytes, "cpu_seconds": s.upload_cpu_seconds,
                        "wall_seconds": s.upload_wall_seconds}
    if args.through_child:
        report["through_child"] = _through_child(args.through_child, args.seed)
    print(json.dumps(report, indent=1))
    c = report["counts"]
    bad = c.get("error", 0) + c.get("over_time", 0) + c.get("over_memory", 0) \
        + report.get("through_child", {}).get("counts", {}).get("500", 0)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
