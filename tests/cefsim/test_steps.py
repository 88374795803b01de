"""The campaign graph (cefsim.steps) is well formed and names real code."""

from __future__ import annotations

import dataclasses

import pytest

from cefsim import campaign, steps
from cefsim.versions import STEP_VERSIONS


def test_every_step_names_a_compute_function_and_a_versioned_artifact():
    for kind in steps.STEPS:
        if kind.compute is not None:
            assert callable(getattr(campaign, kind.compute)), kind.name
        if kind.makes is not None:
            assert kind.version == STEP_VERSIONS[kind.makes]
        assert kind.unit in ("campaign", "row") and kind.waits in ("campaign", "motion_set", "phase1")
        assert kind.shard in ("one", "blocks", "motions", "density")
        assert (kind.unit == "campaign") == (kind.shard == "one"), kind.name


def test_graph_runs_from_start_to_finalize():
    assert steps.ORDER[0] == "start" and steps.STEP["finalize"].next == ()
    # Phase 2 loops over rounds; everything else moves forward in ORDER
    for kind in steps.STEPS:
        for later in kind.next:
            if (kind.name, later) not in (("phase2_shard", "phase2_shard"), ("sweep_shard", "start"), ("start", "start")):
                assert steps.ORDER.index(later) > steps.ORDER.index(kind.name), (kind.name, later)


def test_check_graph_refuses_unknown_and_unreachable_kinds(monkeypatch):
    declared = steps.STEPS
    bad = tuple(dataclasses.replace(k, next=k.next + ("merge_all",)) if k.name == "plan" else k for k in declared)
    monkeypatch.setattr(steps, "STEPS", bad)
    monkeypatch.setattr(steps, "STEP", {k.name: k for k in bad})
    with pytest.raises(ValueError, match="undeclared kinds \\['merge_all'\\]"):
        steps.check_graph()
    cut = tuple(dataclasses.replace(k, next=tuple(n for n in k.next if n != "report_density")) for k in declared)
    monkeypatch.setattr(steps, "STEPS", cut)
    monkeypatch.setattr(steps, "STEP", {k.name: k for k in cut})
    with pytest.raises(ValueError, match="unreachable from start: \\['report_density'\\]"):
        steps.check_graph()


def test_row_steps_name_their_row_kind_once(monkeypatch):
    assert set(steps.BY_ROW) == {"sweep", "phase1", "plan", "phase2", "report"}
    assert all(steps.BY_ROW[k.row] is k for k in steps.STEPS if k.unit == "row")
    twice = tuple(dataclasses.replace(k, row="phase2") if k.name == "report_density" else k for k in steps.STEPS)
    monkeypatch.setattr(steps, "STEPS", twice)
    with pytest.raises(ValueError, match="same row kind"):
        steps.check_graph()
    unnamed = tuple(dataclasses.replace(k, row=None) if k.name == "phase1_shard" else k for k in steps.STEPS)
    monkeypatch.setattr(steps, "STEPS", unnamed)
    with pytest.raises(ValueError, match="phase1_shard: unit 'row' and row kind None disagree"):
        steps.check_graph()
