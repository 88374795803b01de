"""The sharded data path: Phase 1 and Phase 2 kept as parts, the report read block by block.

Results never depend on how the motions were sharded (same bytes for 1 and 7 shards,
with report blocks smaller than the campaign, so parts and blocks cross each other), and
a report over many blocks equals the one-block report up to float summation order.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import cefsim.phase1 as phase1_module
from cefsim.analysis.phase2 import plan_phase2
from cefsim.campaign import bundle_files, prepare_image, prepare_motion_set, run_campaign
from cefsim.phase1 import Phase1Parts, Phase1Result, report_blocks, run_phase1
from cefsim.spec import parse_spec


def _spec(accelerator: str, mode: str, margin: str = "absolute") -> dict:
    # absolute margins: one Phase 2 round, except the relative case (rounds over many blocks)
    return {
        "robot": "jaco2", "accelerator": accelerator, "mode": mode, "seed": 3, "margin": margin,
        "motion_set": {"poses": 64, "motions": 96, "grid": 16, "seed": 1},
        "environments": {"densities": ["D1", "D3"], "count": 30, "seed": 2},
    }


def _files(spec: dict, n_shards: int) -> dict[str, bytes]:
    report, results = run_campaign(parse_spec(spec), n_shards=n_shards)
    files = bundle_files(results, report)
    del files["report.html"]
    return files


def _close(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-300), (path, a, b)
    else:
        assert a == b, (path, a, b)


@pytest.mark.parametrize("accelerator,mode,margin", [
    ("A1", "exhaustive", "absolute"), ("A2", "cef-aware", "absolute"), ("A3", "cef-aware", "absolute"),
    ("A4", "uniform", "absolute"), ("A3_scaled", "exhaustive", "absolute"), ("A2", "cef-aware", "relative")])
def test_shard_count_never_changes_bytes_and_blocks_only_round(monkeypatch, accelerator, mode, margin):
    spec = _spec(accelerator, mode, margin)
    one_block = _files(spec, 1)
    monkeypatch.setattr(phase1_module, "REPORT_BLOCK_SITES", 5000)
    image = prepare_image(parse_spec(spec), prepare_motion_set(parse_spec(spec)))
    assert len(report_blocks(image)) > 3
    by_shards = [_files(spec, n) for n in (1, 7)]
    assert by_shards[0] == by_shards[1]
    # the bundle's data files are exact; the report's sums over blocks differ in rounding only
    for name in one_block:
        if name != "report.json":
            assert one_block[name] == by_shards[0][name], name
    _close(json.loads(one_block["report.json"]), json.loads(by_shards[0]["report.json"]))


def test_plan_from_parts_equals_plan_from_merged_result():
    spec = parse_spec(_spec("A2", "cef-aware"))
    motion_set = prepare_motion_set(spec)
    image = prepare_image(spec, motion_set)
    ranges = [(0, 10), (10, 11), (11, 60), (60, 96)]
    parts = [run_phase1(image, motion_set, a, b) for a, b in ranges]
    merged = Phase1Result.merge(parts)
    kw = dict(seed=np.random.SeedSequence([3, 0]), label="D1", confidence=0.95, error_margin=0.05)
    from_parts = plan_phase2("cef-aware", Phase1Parts.of(parts, image), image, 30, **kw)
    from_merged = plan_phase2("cef-aware", merged, image, 30, **kw)
    assert from_parts.to_bytes() == from_merged.to_bytes()
    assert from_parts.sites.size > 0
    # rows_between reads across part boundaries
    lo, hi = int(image.indptr[5]) * image.word_bits, int(image.indptr[70]) * image.word_bits
    rows = Phase1Parts.of(parts, image).rows_between(lo, hi)
    keep = (merged.site >= lo) & (merged.site < hi)
    assert np.array_equal(rows.site, merged.site[keep]) and np.array_equal(rows.cef, merged.cef[keep])
    assert rows.fault_sites == hi - lo
