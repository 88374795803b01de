"""The sharded data path: Phase 1 and Phase 2 kept as parts, the report read block by block.

Results never depend on how the motions were sharded (same bytes for 1 and 7 shards,
with report blocks smaller than the campaign, so parts and blocks cross each other), and
a report over many blocks equals the one-block report up to float summation order.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import cefsim.phase1 as phase1_module
from cefsim.analysis.phase2 import plan_phase2
from cefsim.campaign import bundle_files, prepare_image, prepare_motion_set
from cefsim.local_executor import run_campaign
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
        if name not in ("report.json", "checksums.json"):
            assert one_block[name] == by_shards[0][name], name
    _close(json.loads(one_block["report.json"]), json.loads(by_shards[0]["report.json"]))
    # checksums.json: the same for every file but the report's (report.html is left out here)
    sums = [{k: v for k, v in json.loads(f["checksums.json"]).items() if not k.startswith("report.")}
            for f in (one_block, by_shards[0])]
    assert sums[0] == sums[1] and set(sums[0]) == set(one_block) - {"report.json", "checksums.json"}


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


def _counting(parts: Phase1Parts) -> tuple[Phase1Parts, list[int]]:
    """``parts`` with a loader that records every part it reads."""
    loads: list[int] = []

    def load(i):
        loads.append(i)
        return parts.part(i)

    return Phase1Parts(parts.ranges, parts.summaries, load, parts.indptr), loads


@pytest.mark.parametrize("mode", ["cef-aware", "uniform"])
def test_report_reads_each_part_once_from_the_shards_tallies(monkeypatch, mode):
    """A density's report section reads every Phase-1 part once (models, per-structure sums
    and the cef / cs_volume scores in one pass; the curves from the kept models) when its
    tally comes from the shards' stored tallies (``density_tally``): cef-aware rounds and a
    single round add up to the tally, uniform rounds (a site measured in two rounds is one
    row of the tally) do not and are read. Same section either way."""
    from cefsim.analysis import mitigation
    from cefsim.analysis.phase2 import Phase2Tally, density_tally, tally
    from cefsim.analysis.report import density_section

    spec = parse_spec(_spec("A2", mode, "relative"))
    _, results = run_campaign(spec, n_shards=3)
    phase1 = phase1_module.as_parts(results.phase1, results.image)
    monkeypatch.setattr(phase1_module, "REPORT_BLOCK_SITES", 5000)  # blocks cross parts
    monkeypatch.setattr(mitigation, "SPILL_MEMORY_BYTES", 2000)  # most kept models go to disk
    image = results.image
    for label, counts in results.counts.items():
        plan, rounds, envs = results.plans[label], results.rounds[label], results.environments[label]
        assert rounds > 1
        summed = None
        for i, (lo, hi) in enumerate(counts.bounds):  # each shard's tally, as stored beside its counts
            t = Phase2Tally.of(plan, phase1.rows_between(lo, hi), counts.part(i))
            summed = t if summed is None else summed + t
        whole = tally(plan, phase1, counts, image)
        got = density_tally(plan, lambda: summed, phase1, image, rounds)
        if mode == "uniform":
            assert got is None
            assert not all(np.array_equal(getattr(summed, k), getattr(whole, k)) for k in vars(whole))
            continue
        assert all(np.array_equal(getattr(got, k), getattr(whole, k)) for k in vars(whole))
        assert summed.zero_rows == rounds * whole.zero_rows  # what density_tally corrects
        counted, loads = _counting(phase1)
        section = density_section(spec, image, counted, plan, counts, envs.density_percent, None, rounds=rounds,
                                  envs=envs, totals=got)
        assert sorted(loads) == list(range(len(phase1)))  # each part once, in one pass
        assert section == density_section(spec, image, phase1, plan, counts, envs.density_percent, None,
                                          rounds=rounds, envs=envs)


def test_model_spill_keeps_models_in_memory_then_on_disk():
    from cefsim.analysis.mitigation import BitProbabilities, ModelSpill

    rng = np.random.default_rng(0)
    models = [BitProbabilities(0.1 * i, np.sort(rng.choice(10**6, 50 + i, replace=False)).astype(np.int64),
                               rng.random(50 + i), 10**6) for i in range(6)]
    spill = ModelSpill(memory_bytes=2 * 16 * 52)  # the first two models fit
    assert list(spill.keep(models)) == models  # passed through unchanged
    assert spill._tmp is not None and len(list(Path(spill._tmp.name).iterdir())) == 4
    for _ in range(2):  # any number of passes
        back = list(spill)
        assert [m.base for m in back] == [m.base for m in models]
        assert all(np.array_equal(a.site, b.site) and np.array_equal(a.p, b.p) and a.fault_sites == b.fault_sites
                   for a, b in zip(back, models))
    folder = Path(spill._tmp.name)
    spill.close()
    assert not folder.exists() and list(spill) == []
