"""The in-process executor (cefsim.local_executor) walks the campaign graph of cefsim.steps:
it visits only declared kinds along declared transitions, calls the graph's compute
functions by their declared names, and refuses a graph whose declaration it does not
follow."""

from __future__ import annotations

import dataclasses
import functools
from collections import Counter

import pytest

from cefsim import campaign as cc
from cefsim import local_executor as lx
from cefsim.local_executor import run_campaign
from cefsim import steps
from cefsim.spec import parse_spec
from cefsim.store import ArtifactStore

# Phase 2 in rounds (relative margin), so phase2_shard → phase2_shard is walked too
SPEC = {
    "robot": "jaco2", "accelerator": "A2", "mode": "cef-aware", "seed": 3,
    "motion_set": {"poses": 48, "motions": 48, "grid": 16, "seed": 1},
    "environments": {"densities": ["D1", "D4"], "count": 10, "seed": 2},
    "error_margin": 0.3, "margin": "relative", "max_rounds": 20,
}
TINY = {
    "robot": "al5d", "accelerator": "A2", "mode": "cef-aware", "error_margin": 0.2, "seed": 7,
    "motion_set": {"poses": 24, "motions": 24, "grid": 16, "seed": 5},
    "environments": {"densities": ["D2"], "count": 8, "seed": 6},
}
MCU = {**TINY, "fault_model": {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.1}, "interleave": 2}}
# what a walk might call instead of the graph's steps: never, if it follows the graph
NOT_STEPS = ("prepare_motion_set", "finish_report", "build_report", "merge_phase1", "merge_phase2")
COMPUTES = sorted({kind.compute for kind in steps.STEPS if kind.compute})


def _spied(monkeypatch, names) -> Counter:
    """Count the calls of ``cefsim.campaign`` functions ``names`` (the real ones run)."""
    calls = Counter()

    def spy(name, real):
        @functools.wraps(real)
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return real(*args, **kwargs)
        return wrapper

    for name in names:
        monkeypatch.setattr(cc, name, spy(name, getattr(cc, name)))
    return calls


def _walk(spec: dict, **kwargs):
    return lx.run(parse_spec(spec), **kwargs)


@pytest.fixture(scope="module")
def rounds_walk():
    """The rounds campaign walked once, with every compute function counted."""
    with pytest.MonkeyPatch.context() as mp:
        calls = _spied(mp, COMPUTES + list(NOT_STEPS))
        stages = []
        report, results, walk = _walk(SPEC, n_shards=3, progress=lambda *a: stages.append(a))
    return report, results, walk, calls, stages


def test_walk_visits_declared_kinds_along_declared_transitions(rounds_walk):
    _, results, walk, _, _ = rounds_walk
    trace = walk.trace
    assert trace[0] == (None, "start") and trace[-1][1] == "finalize"
    for sender, kind in trace[1:]:
        assert kind in steps.STEP[sender].next, (sender, kind)
    # no motion set stored: swept, then start again; every declared kind is visited
    assert {kind for _, kind in trace} == set(steps.STEP)
    assert [kind for _, kind in trace][:3] == ["start", "sweep_shard", "start"]
    assert max(results.rounds.values()) > 1  # the round loop was walked
    visits = Counter(kind for _, kind in trace)
    n = len(walk.ranges)
    assert n == 3 and visits["phase1_shard"] == n
    assert visits["phase2_shard"] == n * sum(results.rounds.values())
    assert visits["plan_density"] == visits["report_density"] == 2 and visits["plan"] == visits["finalize"] == 1
    # each round's rows come after the round before (phase2_shard → phase2_shard), and a
    # density's plan, rounds and report run before the next density's plan (depth first)
    kinds = [kind for _, kind in trace]
    first_plan = kinds.index("plan_density")
    assert kinds[first_plan:first_plan + 1 + n * results.rounds["D1"] + 2] == (
        ["plan_density"] + ["phase2_shard"] * n * results.rounds["D1"] + ["report_density", "plan_density"])


def test_walk_calls_exactly_the_graphs_compute_functions(rounds_walk):
    _, results, walk, calls, _ = rounds_walk
    assert sorted(calls) == COMPUTES  # every declared compute, nothing in NOT_STEPS
    n, labels = len(walk.ranges), list(results.environments)
    assert calls["prepare_image"] == calls["sweep_shard"] == calls["assemble_report"] == 1
    assert calls["phase1_shard"] == n
    assert calls["plan_density"] == calls["density_report"] == len(labels)
    assert calls["phase2_shard"] == n * sum(results.rounds.values())


def test_walk_is_what_run_campaign_returns_and_reports_the_same_stages(rounds_walk):
    report, results, _, _, stages = rounds_walk
    again, _ = run_campaign(parse_spec(SPEC), n_shards=3)
    assert cc.report_json_bytes(again) == cc.report_json_bytes(report)
    finished = [stage for stage, done, total in stages if done >= total]
    # each stage finishes once, in the order cefsim run's log lines have always had
    assert finished == ["motion set", "image", "phase 1", "environments D1", "phase 2 D1",
                        "environments D4", "phase 2 D4"]
    last = {}
    for stage, done, total in stages:
        assert done >= last.get(stage, 0)
        last[stage] = done


def test_compute_is_looked_up_by_its_declared_name(monkeypatch):
    """Renaming a kind's compute in the graph makes the walk call the renamed function."""
    calls = Counter()

    def traced(*args, **kwargs):
        calls["traced"] += 1
        return cc.phase1_shard(*args, **kwargs)

    monkeypatch.setattr(cc, "traced_phase1_shard", traced, raising=False)
    renamed = dataclasses.replace(steps.STEP["phase1_shard"], compute="traced_phase1_shard")
    monkeypatch.setattr(steps, "STEP", {**steps.STEP, "phase1_shard": renamed})
    original = _spied(monkeypatch, ["phase1_shard"])
    report, _, walk = _walk(TINY, n_shards=2)
    assert calls["traced"] == original["phase1_shard"] == len(walk.ranges) == 2
    monkeypatch.undo()
    assert cc.report_json_bytes(_walk(TINY, n_shards=2)[0]) == cc.report_json_bytes(report)


def _declare(monkeypatch, name: str, **changes):
    monkeypatch.setattr(steps, "STEP", {**steps.STEP, name: dataclasses.replace(steps.STEP[name], **changes)})


def test_undeclared_transition_raises(monkeypatch):
    _declare(monkeypatch, "phase2_shard", next=("phase2_shard",))
    with pytest.raises(lx.GraphError, match="step phase2_shard sent report_density, which cefsim.steps does not"):
        _walk(TINY, n_shards=1)
    monkeypatch.undo()
    _declare(monkeypatch, "start", next=("sweep_shard", "plan", "start"))
    with pytest.raises(lx.GraphError, match="step start sent phase1_shard"):
        _walk(TINY, n_shards=1)


def test_undeclared_kind_raises(monkeypatch):
    """A kind the graph does not declare, whether a step sends it or the graph lost it."""
    _declare(monkeypatch, "plan", next=steps.STEP["plan"].next + ("merge_all",))
    monkeypatch.setitem(lx.HANDLERS, "plan", lambda walk, step: [("merge_all", None)])
    with pytest.raises(lx.GraphError, match="step kind 'merge_all' is not declared"):
        _walk(TINY, n_shards=1)
    monkeypatch.undo()
    monkeypatch.setattr(steps, "STEP", {name: kind for name, kind in steps.STEP.items() if name != "plan"})
    with pytest.raises(lx.GraphError, match="step kind 'plan' is not declared"):
        _walk(TINY, n_shards=1)


def test_handlers_are_checked_against_the_declaration(monkeypatch):
    extra = dataclasses.replace(steps.STEP["plan"], name="merge_all", next=())
    monkeypatch.setattr(steps, "STEP", {**steps.STEP, "merge_all": extra})
    with pytest.raises(lx.GraphError, match="declares"):
        lx.check_handlers()
    monkeypatch.undo()
    monkeypatch.setattr(steps, "STEPS", tuple(dataclasses.replace(k, merge=None) if k.name == "phase1_shard" else k
                                              for k in steps.STEPS))
    with pytest.raises(lx.GraphError, match="merges"):
        lx.check_handlers()
    monkeypatch.undo()
    lx.check_handlers()


def test_a_stored_motion_set_is_not_swept_again(tmp_path, monkeypatch):
    store = ArtifactStore(tmp_path)
    first, _, swept = _walk(TINY, store=store, n_shards=2)
    assert [kind for _, kind in swept.trace][:3] == ["start", "sweep_shard", "start"]
    calls = _spied(monkeypatch, ["sweep_shard", "prepare_image"])
    again, results, walk = _walk(TINY, store=store, n_shards=2)
    assert [kind for _, kind in walk.trace][:2] == ["start", "phase1_shard"]
    assert "sweep_shard" not in calls and calls["prepare_image"] == 1
    assert results.motion_set.to_bytes() == cc.prepare_motion_set(parse_spec(TINY)).to_bytes()
    assert cc.report_json_bytes(again) == cc.report_json_bytes(first)


def test_reused_phase1_goes_from_start_to_plan(monkeypatch):
    _, previous, _ = _walk(TINY, n_shards=2)
    other = {**TINY, "environments": {**TINY["environments"], "densities": ["D3"]}}
    calls = _spied(monkeypatch, ["sweep_shard", "prepare_image", "phase1_shard"])
    report, results, walk = _walk(other, reuse=previous)
    assert [(s, k) for s, k in walk.trace][:3] == [(None, "start"), ("start", "plan"), ("plan", "plan_density")]
    assert not calls and results.phase1 is not None
    monkeypatch.undo()
    assert cc.report_json_bytes(_walk(other, n_shards=2)[0]) == cc.report_json_bytes(report)


def test_mcu_work_runs_inside_the_declared_steps(monkeypatch):
    """Event Phase 1 beside phase1_shard (also when the single-bit Phase 1 is reused),
    the event plan beside plan_density, event Phase 2 beside round-0 phase2_shard: no
    other kind is visited."""
    single = parse_spec(TINY)
    _, previous = run_campaign(single, n_shards=2)
    extras = ["mcu_phase1_shard", "mcu_plan_density", "mcu_phase2_shard", "mcu_density_report"]
    calls = _spied(monkeypatch, extras + ["phase1_shard"])
    report, results, walk = _walk(MCU, reuse=previous)
    kinds = [kind for _, kind in walk.trace]
    assert set(kinds) == set(steps.STEP) - {"sweep_shard"}
    n = len(walk.ranges)
    assert calls["mcu_phase1_shard"] == kinds.count("phase1_shard") == n and "phase1_shard" not in calls
    assert calls["mcu_plan_density"] == calls["mcu_density_report"] == 1
    assert calls["mcu_phase2_shard"] == n  # round 0 only
    assert results.mcu is not None and "mcu" in report["densities"]["D2"]
    monkeypatch.undo()
    fresh, _ = run_campaign(parse_spec(MCU), n_shards=2)
    assert cc.report_json_bytes(fresh) == cc.report_json_bytes(report)
