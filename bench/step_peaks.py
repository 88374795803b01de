"""Peak RSS of each step kind of one campaign run in process (``cefsim.local_executor``).

    PYTHONPATH=. .venv/bin/python bench/step_peaks.py SPEC.json OUT_DIR

Every handler and merge of ``local_executor.HANDLERS`` / ``MERGES`` is wrapped; a thread
samples VmRSS every 10 ms. Per step kind: the highest RSS while one of its steps ran,
the largest rise over the RSS at a step's start, and the kind's total wall time. The
cost model's per-step memory terms (``cefsim/cost_model.json``, e.g. ``mcu.report_peak``)
are fitted to these figures; the whole process's peak is what ``bench/scale.py`` and
``bench/mcu.py --campaigns`` record.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mcu import Meter  # noqa: E402  (bench/mcu.py, beside this file: stdlib imports only)

rss_gib = Meter.rss  # this process's resident set, GiB


def main(spec_path: str, out_dir: str) -> None:
    import cefsim.local_executor as executor
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    high = [0.0]

    def sample():
        while True:
            high[0] = max(high[0], rss_gib())
            time.sleep(0.01)

    threading.Thread(target=sample, daemon=True).start()
    peaks: dict[str, tuple[float, float, float]] = {}

    def wrap(name, handler):
        def measured(*args, **kwargs):
            high[0] = start = rss_gib()
            t0 = time.perf_counter()
            try:
                return handler(*args, **kwargs)
            finally:
                peak = max(high[0], rss_gib())
                old = peaks.get(name, (0.0, 0.0, 0.0))
                peaks[name] = (max(old[0], peak), max(old[1], peak - start), old[2] + time.perf_counter() - t0)

        return measured

    for table, prefix in ((executor.HANDLERS, ""), (executor.MERGES, "merge ")):
        for name, handler in list(table.items()):
            table[name] = wrap(prefix + name, handler)
    t0 = time.perf_counter()
    run_campaign(parse_spec(json.loads(open(spec_path).read())), out_dir)
    print(f"{'step kind':24s} {'peak GiB':>9s} {'rise GiB':>9s} {'wall s':>8s}")
    for name, (peak, rise, wall) in peaks.items():
        print(f"{name:24s} {peak:9.2f} {rise:9.2f} {wall:8.1f}")
    print(f"{'whole run':24s} {max(p for p, _, _ in peaks.values()):9.2f} {'':9s} {time.perf_counter() - t0:8.1f}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2])
