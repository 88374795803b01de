"""The cost model (SPEC §13): shape of the predictions, admission, and one real campaign."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from cefsim import cost
from cefsim.errors import ParameterError
from cefsim.spec import parse_spec

HEAVY = ("numba", "pybullet", "matplotlib", "scipy", "cefsim.phase1", "cefsim.analysis", "cefsim.motion_set")

PAPER_BASE = {"motion_set": {"poses": 16384, "motions": 32768, "grid": 32, "seed": 1},
              "environments": {"densities": ["D1", "D2", "D3", "D4"], "count": 10_000, "seed": 2}}
BOUNDS = {"robot": "puma761", "accelerator": "A1", "mode": "exhaustive",
          "motion_set": {"poses": 65_536, "motions": 131_072, "grid": 128, "seed": 1},
          "environments": {"densities": ["D1", "D2", "D3", "D4", 0.5, 1.5, 2.5, 3.5], "count": 100_000, "seed": 2}}


def spec(**fields):
    data = {"robot": "jaco2", "accelerator": "A2", "mode": "cef-aware",
            "motion_set": {"poses": 1024, "motions": 2048, "grid": 32, "seed": 1},
            "environments": {"densities": ["D1"], "count": 1000, "seed": 2}}
    for key, value in fields.items():
        if isinstance(value, dict):
            data[key] = {**data.get(key, {}), **value}
        else:
            data[key] = value
    return parse_spec(data)


def paper_specs():
    """The SPEC §14 "paper" preset: 3 robots × 5 accelerators × 3 modes."""
    for robot in ("jaco2", "puma761", "al5d"):
        for acc in cost.ACCELERATORS:
            for mode in cost.MODES:
                yield parse_spec({**PAPER_BASE, "robot": robot, "accelerator": acc, "mode": mode})


def test_importing_the_model_does_not_import_the_simulator():
    code = ("import sys, cefsim.cost, cefsim.spec; cefsim.cost.estimate(cefsim.spec.CampaignSpec()); "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


QUANTITIES = ("fault_sites", "phase1_rows", "fi_runs", "cpu_seconds", "stored_bytes", "peak_bytes_whole")


@pytest.mark.parametrize("acc", cost.ACCELERATORS)
@pytest.mark.parametrize("mode", cost.MODES)
@pytest.mark.parametrize("grow", [
    {"motion_set": {"motions": 4096}},
    {"motion_set": {"grid": 64}},
    {"environments": {"count": 4000}},
    {"environments": {"densities": ["D1", "D3"]}},
])
def test_estimates_grow_with_every_size(acc, mode, grow):
    small = cost.estimate(spec(accelerator=acc, mode=mode))
    big = cost.estimate(spec(accelerator=acc, mode=mode, **grow))
    for q in QUANTITIES:
        if q == "peak_bytes_whole" and "count" in grow.get("environments", {}) and mode == "cef-aware":
            continue  # more environments per site, fewer sites (rounds growth falls with E): a smaller per-site term
        assert getattr(big, q) >= getattr(small, q), q
    assert big.cpu_seconds > small.cpu_seconds


def test_voxels_per_motion_follow_grid_and_motion_length():
    v = [cost.voxels_per_motion("jaco2", g, 16384, 32768) for g in (16, 32, 64, 128)]
    assert all(b / a > 3.0 for a, b in zip(v, v[1:]))  # between surface (4×) and volume (8×) scaling
    assert all(b / a < 8.0 for a, b in zip(v, v[1:]))
    # more poses, same motions per pose: shorter motions, fewer voxels
    assert cost.voxels_per_motion("jaco2", 32, 16384, 32768) < cost.voxels_per_motion("jaco2", 32, 256, 512)
    # the paper-scale figures: PUMA 761 41 M swept voxels at G = 32, jaco2 30 M at G = 64
    assert 41e6 / 1.25 < 32768 * cost.voxels_per_motion("puma761", 32, 16384, 32768) < 41e6 * 1.25
    assert 30e6 / 1.25 < 32768 * cost.voxels_per_motion("jaco2", 64, 16384, 32768) < 30e6 * 1.25


def test_unknown_robot_falls_back_to_the_largest_calibrated_robot():
    calibrated = max(cost.voxels_per_motion(r, 32, 1024, 2048) for r in cost.CALIBRATED_ROBOTS)
    assert cost.voxels_per_motion("kuka_iiwa", 32, 1024, 2048) >= calibrated
    assert cost.robot_coefficients("panda")[1] == "fallback"


def _steps(est, names=("image", "phase1", "plan", "phase2", "report", "bundle")):
    return sum(v for k, v in est.cpu_by_step if k in names)


@pytest.mark.parametrize("acc", cost.ACCELERATORS)
@pytest.mark.parametrize("mode", ["exhaustive", "uniform"])
def test_cost_is_linear_in_fault_sites(acc, mode):
    # motions / poses² fixed: the same motion length, so fault sites ∝ motions
    ests = [cost.estimate(spec(accelerator=acc, mode=mode, motion_set={"poses": 64 * n, "motions": 1024 * n * n}))
            for n in (1, 2, 3)]
    sites = [e.fault_sites for e in ests]
    assert sites[1] / sites[0] == pytest.approx(4, rel=1e-3) and sites[2] / sites[0] == pytest.approx(9, rel=1e-3)
    cpu = [_steps(e) for e in ests]
    slope = (cpu[1] - cpu[0]) / (sites[1] - sites[0])
    assert (cpu[2] - cpu[1]) / (sites[2] - sites[1]) == pytest.approx(slope, rel=1e-6)
    assert slope > 0


@pytest.mark.parametrize("mode", ["exhaustive", "cef-aware"])
def test_cost_is_linear_in_environments(mode):
    """Linear at an absolute margin; a relative margin's rounds grow less with more
    environments per site (measured growth points), but the cost still grows."""
    ests = [cost.estimate(spec(mode=mode, margin="absolute", environments={"count": 1000 * n})) for n in (1, 2, 3)]
    for q in ("fi_runs", "cpu_seconds"):
        v = [getattr(e, q) for e in ests]
        assert v[1] > v[0]
        assert v[2] - v[1] == pytest.approx(v[1] - v[0], rel=1e-6)
    relative = [cost.estimate(spec(mode=mode, environments={"count": 1000 * n})) for n in (1, 2, 3, 30)]
    for q in ("fi_runs", "cpu_seconds"):
        v = [getattr(e, q) for e in relative]
        assert v == sorted(v) and v[0] < v[-1], q


def test_uniform_sample_does_not_grow_with_large_populations():
    a = cost.estimate(spec(mode="uniform", environments={"count": 10_000}))
    b = cost.estimate(spec(mode="uniform", environments={"count": 100_000}))
    assert a.fi_runs == pytest.approx(b.fi_runs, rel=0.01)  # Leveugle: ~t²/(4e²) pairs per density


def test_every_campaign_of_the_paper_is_admitted():
    """The default budgets admit every campaign of the paper's evaluation in the layout the
    steps run in (sharded) and refuse the spec at the validation bounds."""
    assert cost.RUNNING_LAYOUT == "sharded"
    worst = {}
    for s in paper_specs():
        # SPEC §6's default relative margin, modelled at the sequential rounds' cap
        for variant in (s, s.model_copy(update={"margin": "relative"})):
            est = cost.estimate(variant)
            cost.admit(est, cost.DEFAULT_BUDGETS)
            for q in ("cpu_seconds", "stored_bytes", "peak_bytes"):
                worst[q] = max(worst.get(q, 0), getattr(est, q))
    # the budgets are not vacuous: the spec at the validation bounds exceeds every one
    bounds = cost.estimate(parse_spec(BOUNDS))
    assert bounds.cpu_seconds > cost.DEFAULT_BUDGETS.cpu_seconds > worst["cpu_seconds"]
    assert bounds.stored_bytes > cost.DEFAULT_BUDGETS.stored_bytes > worst["stored_bytes"]
    assert bounds.peak_bytes > cost.DEFAULT_BUDGETS.memory_bytes > worst["peak_bytes"]


def test_report_block_size_mirrors_the_data_path():
    import cefsim.analysis.mitigation
    import cefsim.phase1
    from services.campaigns import results
    from services.config import Settings

    assert cost.REPORT_BLOCK_SITES == cefsim.phase1.REPORT_BLOCK_SITES
    assert cost.SPILL_MEMORY_BYTES == cefsim.analysis.mitigation.SPILL_MEMORY_BYTES
    assert cost.PART_CACHE_BYTES == Settings().part_cache_bytes and cost.ROW_BYTES == results.ROW_BYTES


def test_puma_a1_exhaustive_is_the_paper_heavyweight():
    spec = parse_spec({**PAPER_BASE, "robot": "puma761", "accelerator": "A1", "mode": "exhaustive"})
    puma = cost.estimate(spec)
    assert 41e6 * 15 / 1.5 < puma.fault_sites < 41e6 * 15 * 1.5  # 15-bit words over ~41 M voxels
    assert puma.peak_bytes_whole > 8 * 2**30  # every row in one process: the OOM of issue 10
    assert puma.peak_bytes < cost.DEFAULT_BUDGETS.memory_bytes  # the sharded data path fits
    cost.admit(puma, cost.DEFAULT_BUDGETS)
    # its report process dominates: per-word arrays of ~4·10⁷ words, every one scored
    parts = dict(puma.peak_by_part)
    per_word = parts.pop("words") + parts.pop("scored_words")
    assert per_word > max(parts.values())


def test_the_bounds_spec_is_refused_naming_the_factor():
    est = cost.estimate(parse_spec(BOUNDS))
    with pytest.raises(ParameterError) as info:
        cost.admit(est, cost.DEFAULT_BUDGETS)
    err = info.value
    assert err.field in ("cpu_seconds", "stored_bytes", "peak_bytes")
    budget = {"cpu_seconds": "CEF_MAX_CPU_SECONDS", "stored_bytes": "CEF_MAX_STORED_BYTES",
              "peak_bytes": "CEF_MEMORY_BUDGET"}[err.field]
    assert budget in err.allowed and "exceeds the budget" in err.message
    parts = dict(est.stored_by_part if err.field == "stored_bytes" else est.peak_by_part)
    named = est.dominant if err.field == "cpu_seconds" else max(parts, key=parts.get)
    assert f"dominant factor {named}" in err.message
    assert cost.verdict(est, cost.DEFAULT_BUDGETS)["admitted"] is False


@pytest.mark.parametrize("factor,budgets", [
    ("cpu_seconds", cost.Budgets(cpu_seconds=1.0, stored_bytes=2**50, memory_bytes=2**50)),
    ("stored_bytes", cost.Budgets(cpu_seconds=1e12, stored_bytes=1000, memory_bytes=2**50)),
    ("peak_bytes", cost.Budgets(cpu_seconds=1e12, stored_bytes=2**50, memory_bytes=2**20)),
])
def test_admission_names_the_exceeded_budget(factor, budgets):
    est = cost.estimate(spec())
    with pytest.raises(ParameterError) as info:
        cost.admit(est, budgets)
    assert info.value.field == factor


def test_to_dict_has_the_spec_fields():
    d = cost.estimate(spec()).to_dict()
    for q in ("fault_sites", "phase1_rows", "fi_runs", "cpu_seconds", "peak_bytes", "stored_bytes", "dominant"):
        assert q in d
    assert set(d["cpu_by_step"]) == set(cost.STEPS)


def test_small_real_campaign_is_predicted_within_2x():
    """A real campaign in process: what it computes and stores vs the estimate."""
    from cefsim.campaign import bundle_files
    from cefsim.local_executor import run_campaign

    s = spec(motion_set={"poses": 128, "motions": 256, "grid": 16}, environments={"count": 50})
    est = cost.estimate(s, layout="whole")
    run_campaign(s)  # compiles the kernels (minutes on a fresh checkout), not priced
    t = time.process_time()
    report, r = run_campaign(s)
    cpu = time.process_time() - t
    files = bundle_files(r, report)
    stored = (len(r.motion_set.to_bytes()) + sum(len(e.to_bytes()) for e in r.environments.values())
              + len(r.image.to_bytes()) + sum(len(p.to_bytes()) for p in r.phase1)
              + sum(len(p.to_bytes()) for p in r.plans.values())
              + sum(len(part.to_bytes()) for c in r.counts.values() for part in c) + sum(len(b) for b in files.values()))
    measured = {
        "fault_sites": r.phase1.fault_sites,
        "phase1_rows": r.phase1.summary.rows,
        "fi_runs": sum(int(part.n_eval.sum()) for c in r.counts.values() for part in c),
        "stored_bytes": stored,
    }
    for q, value in measured.items():
        assert 0.5 <= getattr(est, q) / value <= 2.0, (q, getattr(est, q), value)
    # CPU on a shared machine (and with kernels loaded from numba's cache): a loose check
    assert 0.1 <= est.cpu_seconds / cpu <= 10.0, (est.cpu_seconds, cpu)


def test_cli_estimate_prints_the_estimate_as_json(tmp_path, capsys):
    import json

    from cefsim.cli import main

    path = tmp_path / "spec.json"
    path.write_text(json.dumps(BOUNDS))
    assert main(["estimate", str(path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(cost.estimate(parse_spec(BOUNDS)).to_dict()))
    assert main(["estimate", str(path), "--layout", "whole"]) == 0
    assert json.loads(capsys.readouterr().out)["peak_bytes"] == printed["peak_bytes_whole"]
    path.write_text(json.dumps({**BOUNDS, "motion_set": {"grid": 100}}))
    assert main(["estimate", str(path)]) == 2
    assert "motion_set.grid" in capsys.readouterr().err


def test_relative_margin_is_modelled_as_measured_and_bounded_at_the_rounds_cap():
    """A relative margin's rounds: ``fi_runs`` the pilot times the growth measured for the
    mode and accelerator (``rounds_growth``), at most the cap; ``fi_runs_max`` the cap;
    an accelerator without a measured growth priced at the cap."""
    absolute = spec(mode="cef-aware", margin="absolute")
    assert spec(mode="cef-aware").margin == "relative"  # the default
    assert cost.estimate(spec(mode="cef-aware")).fi_runs > cost.estimate(absolute).fi_runs
    relative = absolute.model_copy(update={"margin": "relative", "max_rounds": 3})
    a, r = cost.estimate(absolute), cost.estimate(relative)
    assert r.fi_runs_round0 == a.fi_runs == a.fi_runs_round0 == a.fi_runs_max
    cap = min(a.fi_runs * cost.SEQUENTIAL_GROWTH**2, r.phase1_rows * 1000)
    assert r.fi_runs_max == pytest.approx(cap, rel=1e-6)
    growth = cost.rounds_growth(cost.load_model(), "cef-aware", relative.accelerator, 1000)
    assert r.fi_runs == pytest.approx(min(cap, a.fi_runs * growth), rel=1e-6)
    assert r.cpu_seconds_max >= r.cpu_seconds > a.cpu_seconds
    many = cost.estimate(absolute.model_copy(update={"margin": "relative", "max_rounds": 100}))
    assert many.fi_runs_max == pytest.approx(many.phase1_rows * 1000, rel=1e-6)  # every row, every environment
    assert many.fi_runs == pytest.approx(a.fi_runs * growth, rel=1e-6) and many.fi_runs < many.fi_runs_max
    capped = cost.estimate(absolute.model_copy(update={"margin": "relative", "max_fi_runs": 12345}))
    assert capped.fi_runs == capped.fi_runs_max == 12345
    unmeasured = cost.estimate(spec(mode="uniform"))  # no growth measured for uniform: the cap
    assert unmeasured.fi_runs == unmeasured.fi_runs_max > unmeasured.fi_runs_round0


def test_rounds_growth_is_interpolated_between_measured_environment_counts():
    """Growth points ``[[E, g], …]``: the measured values at their E, log-log between them,
    the nearest end outside; a single value holds at every E; unmeasured is None."""
    model = {"rounds_growth": {"cef-aware": {"A1": [[10_000, 4.0], [100, 64.0]], "A2": 2.0}}}
    growth = lambda acc, E: cost.rounds_growth(model, "cef-aware", acc, E)
    assert growth("A1", 100) == 64.0 and growth("A1", 10_000) == pytest.approx(4.0)
    assert growth("A1", 1000) == pytest.approx(16.0)  # halfway in log E: the geometric mean
    assert growth("A1", 10) == 64.0 and growth("A1", 10**6) == 4.0
    assert growth("A2", 10) == growth("A2", 10**6) == 2.0
    assert growth("A3", 1000) is None
    assert growth("A1", 300) > growth("A1", 3000) > growth("A1", 9000)


def test_rounds_growth_per_grid_is_interpolated_between_measured_grids():
    """Growth points per grid: each grid's points at its grid, log-log in the grid between
    measured grids, the smallest grid's below it, None (the cap) above the largest."""
    model = {"rounds_growth": {"cef-aware": {"A4": {"32": [[300, 64.0], [10_000, 8.0]], "64": [[10_000, 512.0]]}}}}
    growth = lambda G, E: cost.rounds_growth(model, "cef-aware", "A4", E, G)
    assert growth(32, 10_000) == pytest.approx(8.0) and growth(64, 10_000) == 512.0
    assert growth(8, 300) == growth(32, 300) == 64.0
    assert growth(45, 10_000) == pytest.approx(8.0 * 64.0 ** math.log2(45 / 32))
    assert growth(64, 300) == 512.0  # one point holds at every environment count
    assert growth(128, 10_000) is None
    shipped = cost.load_model()
    assert shipped["rounds_growth"]["cef-aware"]["A4"]["64"]  # measured at G = 64 (bench/out)
    coarse = cost.estimate(spec(accelerator="A4", motion_set={"grid": 128}))
    assert coarse.fi_runs == coarse.fi_runs_max > coarse.fi_runs_round0  # above G = 64: the cap


# Paper-scale runs recorded by bench/scale.py: the model's calibration sample at G = 32
# and G = 64, and later runs (al5d G = 64, out of the sample); the peaks of those that ran
# today's report step
RECORDED = ("scale-service-jaco2.json", "scale-campaign-al5d.json", "scale-campaign-puma761.json",
            "scale-puma761-A1-service-filestore.json", "scale-campaign-jaco2-g64.json",
            "scale-campaign-jaco2-g64-A3.json", "scale-jaco2-g64-A4-report-memory.json",
            "scale-jaco2-g64-A2.json", "scale-campaign-al5d-g64-A4.json", "mcu-campaigns.json",
            "mcu-campaigns-a4.json")
RECORDED_PEAKS = ("scale-jaco2-g64-A4-report-memory.json", "scale-campaign-puma761-A1-report-memory.json",
                  "scale-jaco2-g64-A2.json", "scale-campaign-al5d-g64-A4.json", "mcu-campaigns.json",
                  "mcu-campaigns-a4.json")


def _recorded_runs(names):
    import json
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[2] / "bench"))
    try:
        from calibrate_cost import scale_run_spec
    finally:
        sys.path.pop(0)
    out = Path(__file__).parents[2] / "bench" / "out"
    for name in names:
        for run in json.loads((out / name).read_text())["runs"]:
            if run.get("case") in ("campaign", "service") and run.get("status") == "ok" and run.get("fi_runs"):
                yield name, run, cost.estimate(parse_spec(scale_run_spec(run)))


def test_the_model_predicts_the_recorded_paper_scale_runs_within_2x():
    """CPU seconds of every recorded paper-scale campaign (three robots at G = 32, jaco2 at
    G = 64, every accelerator; in process and through one worker; jaco2 mcu campaigns of
    A2 and A4 at I = 1/2/4) within 2× of the model, and the peaks measured on today's
    report step; jaco2 G = 64 × A4 (3.7 GiB) admitted
    at the default 4 GiB. (FI runs are not within 2× per robot: a relative margin's
    rounds grow 4–19× over the pilot at G = 32 by robot; the model takes their mean.)"""
    ratios = {}

    def key(name, run):
        fault_model = (run.get("spec") or {}).get("fault_model", {})
        mcu = f":mcu I={fault_model['interleave']}" if fault_model.get("kind") == "mcu" else ""
        return f"{name}:{run['robot']}:G{run['grid']}:{run['accelerator']}:{run['where']}{mcu}"

    for name, run, est in _recorded_runs(RECORDED):
        ratios[key(name, run)] = (run["cpu"] / est.cpu_seconds,)
    for name, run, est in _recorded_runs(RECORDED_PEAKS):
        peak = max(p["peak"] for p in run["procs"])
        ratios[key(name, run) + ":peak"] = (peak / est.peak_bytes,)
        cost.admit(est, cost.DEFAULT_BUDGETS)
    assert len(ratios) >= 30
    outside = {k: [round(r, 2) for r in v] for k, v in ratios.items() if not all(0.5 <= r <= 2.0 for r in v)}
    assert not outside, outside


def test_sequential_constants_match_the_rounds():
    from cefsim.analysis import sequential

    assert cost.SEQUENTIAL_GROWTH == sequential.DEFAULT_GROWTH
    assert cost.DEFAULT_MAX_ROUNDS == sequential.DEFAULT_MAX_ROUNDS


MCU = {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}}


@pytest.mark.parametrize("acc", cost.ACCELERATORS)
@pytest.mark.parametrize("interleave", [1, 2, 4])
def test_mcu_spec_is_priced_above_single_by_the_calibrated_factor(acc, interleave):
    """An mcu spec costs the single-bit campaign plus event Phase 1 (the single-bit Phase 1
    per fault site × the calibrated per-event ratio, per event site), event Phase 2 and
    the report's event passes; event sites follow SPEC §15's layout."""
    single = cost.estimate(spec(accelerator=acc))
    mcu_spec = spec(accelerator=acc, fault_model={**MCU, "interleave": interleave})
    mcu = cost.estimate(mcu_spec)
    model = cost.load_model()
    s = cost.sizes(mcu_spec)
    B = s["word_bits"]
    assert mcu.event_sites == pytest.approx(sum(s["fault_sites"] * (1 - (k - 1) / (B * interleave)) for k in (1, 2, 3)),
                                            abs=1.0)
    assert 2.5 * mcu.fault_sites < mcu.event_sites <= 3 * mcu.fault_sites  # ~3 sizes, a few starts fewer per row
    ratio, calibrated = cost._by_interleave(model["mcu"]["phase1_ratio"], acc, interleave)
    assert calibrated == (acc in model["mcu"]["phase1_ratio"]) and mcu.mcu_model == ("calibrated" if calibrated else "fallback")
    if interleave == 1:  # size 3 puts 3 cells in a word: the SEC-DED residual Phase 1 runs too
        ratio += cost._by_interleave(model["mcu"]["secded_ratio"], acc, interleave)[0]
    steps, base = dict(mcu.cpu_by_step), dict(single.cpu_by_step)
    assert steps["mcu_phase1"] == pytest.approx(base["phase1"] * ratio * mcu.event_sites / mcu.fault_sites, rel=1e-6)
    assert steps["mcu_phase1"] > base["phase1"]
    assert {k: steps[k] for k in base} == pytest.approx(base)  # the single-bit campaign runs in full
    assert mcu.cpu_seconds == pytest.approx(single.cpu_seconds + sum(steps[k] for k in ("mcu_phase1", "mcu_phase2", "mcu_report")))
    assert mcu.cpu_seconds > single.cpu_seconds and mcu.peak_bytes > single.peak_bytes
    assert mcu.stored_bytes > single.stored_bytes and mcu.mcu_fi_runs > 0
    assert (single.event_sites, single.event_rows, single.mcu_fi_runs, single.mcu_model) == (0, 0, 0, "")


def test_mcu_steps_carry_their_event_arrays_and_g64_a4_is_refused():
    """What the event rows add to each step of the sharded data path (``mcu.report_peak``):
    a Phase 1 shard its share of them, the report step its per-word event arrays and a
    part per event row, the bundle one report block's rows. jaco2 G = 64 × A4 (134 M
    words: 6 GiB of per-word event arrays at the 48 B/word measured at G = 32) is refused
    at the default 4 GiB, naming the memory per process and the event words; its
    single-bit campaign is admitted (3.7 GiB)."""
    coef = cost.load_model()["mcu"]["report_peak"]
    paper = {"motion_set": {"poses": 16384, "motions": 32768, "grid": 64}, "environments": {"count": 10000, "densities": ["D2"]}}
    mcu_spec = spec(accelerator="A4", fault_model={**MCU, "interleave": 4}, **paper)
    est, single = cost.estimate(mcu_spec), cost.estimate(spec(accelerator="A4", **paper))
    s = cost.sizes(mcu_spec)
    parts = dict(est.peak_by_part)
    assert parts["event_words"] == int(s["words"] * coef["bytes_per_word"])
    assert parts["event_rows_report"] == pytest.approx(est.event_rows * coef["bytes_per_event_row"], rel=1e-6)
    assert est.peak_bytes == sum(parts.values()) > single.peak_bytes
    cost.admit(single, cost.DEFAULT_BUDGETS)
    with pytest.raises(ParameterError) as refused:
        cost.admit(est, cost.DEFAULT_BUDGETS)
    assert refused.value.field == "peak_bytes" and "event_words" in refused.value.message
    assert "CEF_MEMORY_BUDGET" in refused.value.allowed
    # at G = 32 the same spec fits; its report step is the peak (per-word arrays)
    small = cost.estimate(spec(accelerator="A4", fault_model={**MCU, "interleave": 4},
                               **{**paper, "motion_set": {**paper["motion_set"], "grid": 32}}))
    cost.admit(small, cost.DEFAULT_BUDGETS)
    assert "event_words" in dict(small.peak_by_part)


def test_mcu_event_sites_match_the_layout_enumeration():
    """``cost.event_sites`` from a fault-site count equals ``event_counts`` of the layout
    (A4 and A3: rows always full; A2: short last rows make the model an upper bound)."""
    from cefsim.accelerators import encode_image
    from cefsim.events import event_counts, event_layout
    from cefsim.synthetic import synthetic_motion_set

    ms = synthetic_motion_set(6, 16, seed=3)
    for acc in ("A2", "A3", "A4"):
        image = encode_image(acc, ms)
        for interleave in (1, 2, 4):
            s = spec(accelerator=acc, fault_model={**MCU, "interleave": interleave})
            model = cost.event_sites(s, {"fault_sites": float(image.fault_sites), "word_bits": image.word_bits})
            exact = int(event_counts(event_layout(image, interleave), (1, 2, 3)).sum())
            if acc == "A2":  # each motion's short last row counted as a full one: at most I·B starts per size more
                assert exact <= model <= exact + ms.n_motions * interleave * image.word_bits * 3
            else:
                assert model == pytest.approx(exact, rel=1e-12)
