"""A real mcu campaign against the cost model: in a file of its own, so that a whole-suite
run (``after_warm``, also with ``--dist loadfile``) takes it last, once ``cefsim.warm``
has compiled the event kernels it would otherwise compile a second time."""

from __future__ import annotations

import time

import pytest

from cefsim import cost

from .test_cost import MCU, spec


@pytest.mark.after_warm
def test_small_real_mcu_campaign_is_predicted_within_2x():
    """A real mcu campaign in process: its event sites, event rows and event Phase 2 runs
    (report.json's ``mcu`` sections) vs the estimate; CPU loosely, as the single-bit test."""
    from cefsim.local_executor import run_campaign

    s = spec(motion_set={"poses": 128, "motions": 256, "grid": 16}, environments={"count": 50},
             fault_model={**MCU, "interleave": 2})
    est = cost.estimate(s, layout="whole")
    run_campaign(s)  # compiles the event kernels (minutes on a fresh checkout), not priced
    t = time.process_time()
    report, _ = run_campaign(s)
    cpu = time.process_time() - t
    sections = [d["mcu"] for d in report["densities"].values()]
    measured = {"event_sites": sections[0]["fi_runs_phase1"], "event_rows": sections[0]["phase1_rows"],
                "mcu_fi_runs": sum(m["fi_runs"] for m in sections)}
    for q, value in measured.items():
        assert 0.5 <= getattr(est, q) / value <= 2.0, (q, getattr(est, q), value)
    assert 0.1 <= est.cpu_seconds / cpu <= 10.0, (est.cpu_seconds, cpu)
