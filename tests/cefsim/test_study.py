"""Studies (SPEC §14): expansion of axes over dotted spec paths, refusals, the in-process
runner and the study report built from campaign reports."""

from __future__ import annotations

import csv
import io
import json

import pytest

from cefsim.errors import ParameterError
from cefsim.spec import parse_spec
from cefsim.store import ArtifactStore
from cefsim.study import estimate_study as study_estimate
from cefsim.study import (
    MAX_STUDY_CAMPAIGNS,
    StudyBudgets,
    admit_study,
    allowed_axis_paths,
    expand_study,
)
from cefsim.local_executor import run_study
from cefsim.study_report import cef_over, study_bundle, study_report

TINY_BASE = {
    "robot": "jaco2",
    "motion_set": {"poses": 64, "motions": 96, "grid": 16, "seed": 1},
    "environments": {"densities": ["D1", "D2"], "count": 20, "seed": 2},
}
SMALL_STUDY = {"name": "small", "base": TINY_BASE,
               "axes": {"accelerator": ["A2", "A3_scaled"], "mode": ["exhaustive", "cef-aware"]}}


def test_product_order_and_content_ids():
    study = expand_study(SMALL_STUDY)
    assert [c.axis_values for c in study.campaigns] == [
        {"accelerator": "A2", "mode": "exhaustive"}, {"accelerator": "A2", "mode": "cef-aware"},
        {"accelerator": "A3_scaled", "mode": "exhaustive"}, {"accelerator": "A3_scaled", "mode": "cef-aware"}]
    first = study.campaigns[1]
    assert first.spec == parse_spec({**TINY_BASE, "accelerator": "A2", "mode": "cef-aware"})
    assert first.campaign_id == first.spec.digest()
    assert len({c.campaign_id for c in study.campaigns}) == 4


def test_campaign_repeated_by_content_is_one():
    # robot "jaco2" is the base's own value: both points are the same campaign.
    study = expand_study({"base": TINY_BASE, "axes": {"robot": ["jaco2", "jaco2"], "mode": ["uniform"]}})
    assert len(study.campaigns) == 2 and len(study.unique) == 1


def test_nested_paths_and_object_values():
    study = expand_study({"base": TINY_BASE, "axes": {"motion_set.grid": [16, 32],
                                                     "environments": [{"densities": ["D3"], "count": 5}]}})
    assert [c.spec.motion_set.grid for c in study.campaigns] == [16, 32]
    assert all(c.spec.environments.densities == ["D3"] and c.spec.environments.count == 5 for c in study.campaigns)
    assert study.campaigns[0].spec.motion_set.poses == 64  # the base's other fields stay


def test_paper_preset():
    study = expand_study({"name": "paper", "preset": "paper"})
    assert len(study.campaigns) == 45
    spec = study.campaigns[0].spec
    assert spec.environments.densities == ["D1", "D2", "D3", "D4"] and spec.environments.count == 10_000
    assert (spec.motion_set.poses, spec.motion_set.motions) == (16_384, 32_768)
    assert {c.spec.robot for c in study.campaigns} == {"jaco2", "puma761", "al5d"}
    assert {c.spec.mode for c in study.campaigns} == {"exhaustive", "cef-aware", "uniform"}
    # A base scales the preset down, an axis narrows it.
    quick = expand_study({"preset": "paper", "base": {"environments": {"count": 1000}}, "axes": {"robot": ["al5d"]}})
    assert len(quick.campaigns) == 15
    assert quick.campaigns[0].spec.environments.count == 1000
    assert quick.campaigns[0].spec.environments.densities == ["D1", "D2", "D3", "D4"]


def test_bad_axis_path_names_it_and_the_allowed_ones():
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axes": {"motion_set.gird": [16, 32]}})
    assert err.value.field == "axes.motion_set.gird"
    allowed = err.value.allowed.split(", ")
    assert allowed == allowed_axis_paths()
    assert {"robot", "motion_set", "motion_set.grid", "environments.count", "fit_raw", "reuse_n"} <= set(allowed)


def test_bad_value_names_the_axis_and_value():
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axes": {"motion_set.grid": [16, 24]}})
    assert err.value.field == "axes.motion_set.grid=24: motion_set.grid"
    assert "power of two" in err.value.message
    with pytest.raises(ParameterError) as err:
        expand_study({"base": {**TINY_BASE, "fit_raw": -1}, "axes": {"mode": ["uniform"]}})
    assert err.value.field.startswith("base.fit_raw")


def test_refusals_of_shape_and_size():
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axes": {"seed": list(range(17)), "fit_raw": [float(x) for x in range(1, 18)]}})
    assert err.value.field == "axes" and str(MAX_STUDY_CAMPAIGNS) in err.value.allowed
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axes": {"mode": []}})
    assert err.value.field == "axes.mode"
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "preset": "thesis"})
    assert err.value.field == "preset"
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axis": {}})
    assert err.value.field == "axis"
    with pytest.raises(ParameterError) as err:
        expand_study({"base": TINY_BASE, "axes": {"motion_set": [{"grid": 16}], "motion_set.grid": [32]}})
    assert err.value.field == "axes.motion_set.grid"


def test_admission_names_the_dominant_factor():
    study = expand_study({"base": TINY_BASE, "axes": {"accelerator": ["A2", "A4"]}})
    estimate = admit_study(study, StudyBudgets(cpu_seconds=1e9, stored_bytes=10**15, memory_bytes=10**15))
    assert [r["campaign"] for r in estimate["campaigns"]] == [c.campaign_id for c in study.unique]
    # A2 and A4 share the motion set and the environments: counted once in the total
    assert estimate["total"]["cpu_seconds_unshared"] == pytest.approx(sum(r["cpu_seconds"] for r in estimate["campaigns"]))
    assert estimate["total"]["cpu_seconds"] < estimate["total"]["cpu_seconds_unshared"]
    # A budget between the two campaigns' predictions refuses the costlier one, by name.
    cheap, dear = sorted(zip(estimate["campaigns"], study.unique), key=lambda rc: rc[0]["cpu_seconds"])
    between = (cheap[0]["cpu_seconds"] + dear[0]["cpu_seconds"]) / 2
    with pytest.raises(ParameterError) as err:
        admit_study(study, StudyBudgets(cpu_seconds=between, stored_bytes=10**15, memory_bytes=10**15))
    assert err.value.field == "cpu_seconds"
    assert f'accelerator="{dear[1].spec.accelerator}"' in err.value.message


def _curve(fit_left):
    fractions = [i / (len(fit_left) - 1) for i in range(len(fit_left))]
    return {"fraction": fractions, "fit_left": fit_left, "protected_bits": [0] * len(fit_left), "reduction": []}


def test_cef_over_interpolates_and_skips_zeros():
    cef = _curve([8.0, 4.0, 0.0])  # FIT left 8 at f=0, 4 at 0.5, 0 at 1
    other = _curve([8.0, 6.0, 2.0])
    result = cef_over({"cef": cef, "uniform": other}, "uniform")
    # f = 0.1: other 8 - 0.4 = 7.6, cef 8 - 0.8 = 7.2
    assert result["at"]["0.1"] == pytest.approx(7.6 / 7.2)
    assert result["at"]["0.5"] == pytest.approx(6.0 / 4.0)
    assert result["f_zero_cef"] == 1.0 and result["f_zero_other"] is None
    assert result["points"] == 99  # cef reaches 0 only at f = 1, outside the grid


@pytest.fixture(scope="module")
def small_bundle(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    files = run_study(expand_study(SMALL_STUDY), root / "out", store=ArtifactStore(root / "cache"))
    return root, files


def test_run_study_writes_the_bundle(small_bundle):
    root, files = small_bundle
    for name in ("report.json", "report.html", "table.csv"):
        assert (root / "out" / name).read_bytes() == files[name]
    report = json.loads(files["report.json"])
    study = expand_study(SMALL_STUDY)
    assert report["study"] == study.spec.canonical()
    assert [i["campaign"] for i in report["campaigns"]["items"]] == [c.campaign_id for c in study.campaigns]
    assert len(report["table"]) == 4 * 2
    rows = list(csv.DictReader(io.StringIO(files["table.csv"].decode())))
    assert len(rows) == 8 and rows[0]["accelerator"] == "A2" and rows[0]["density"] == "D1"
    html = files["report.html"].decode()
    assert html.count("<svg") == 6 and "no campaign" not in html


def test_error_vs_exhaustive_and_runs_come_from_the_campaign_reports(small_bundle):
    root, files = small_bundle
    report = json.loads(files["report.json"])
    study = expand_study(SMALL_STUDY)
    campaign_reports = {c.campaign_id: json.loads((root / "out" / "campaigns" / c.campaign_id / "report.json").read_text())
                        for c in study.unique}
    for row in report["table"]:
        own = campaign_reports[row["campaign"]]["densities"][row["density"]]
        assert row["p_sdc"] == own["p_sdc"] and row["fi_runs"] == own["fi_runs"]
        if row["mode"] == "exhaustive":
            assert row["error_vs_exhaustive"] is None and row["speedup"] == 1.0
            continue
        exact_id = row["error_vs_exhaustive"]["exhaustive_campaign"]
        exact = campaign_reports[exact_id]["densities"][row["density"]]["p_sdc"]["estimate"]
        assert campaign_reports[exact_id]["spec"]["accelerator"] == row["accelerator"]
        assert row["error_vs_exhaustive"]["rel_error"] == pytest.approx(abs(own["p_sdc"]["estimate"] - exact) / exact)
        fault_sites = campaign_reports[row["campaign"]]["fault_sites"]
        assert row["fi_runs_phase1"] == fault_sites
        assert row["speedup"] == pytest.approx(fault_sites * 20 / (fault_sites + own["fi_runs"]))
    # The study report is a pure function of the campaign reports: the same bytes from the
    # stored files (keys sorted, as the service reads them) as from memory (run_study).
    assert study_bundle(study, campaign_reports) == files
    assert study_report(study, campaign_reports) == report


def test_paper_rows_name_paper_figure_measured_and_how(small_bundle):
    _, files = small_bundle
    paper = {r["id"]: r for r in json.loads(files["report.json"])["paper"]}
    for key in ("speedup_cef_aware", "cef_over_uniform_pooled", "cef_over_bit_position_pooled",
                "cef_over_access_frequency_pooled", "cef_share_A2_fraction_cef_gt_6", "cef_over_box_volume_A2",
                "ideal_A2", "fit_A3", "M_A2", "cpu_hours_exhaustive"):
        assert {"claim", "paper", "measured", "how", "reading"} <= set(paper[key]), key
    assert paper["speedup_cef_aware"]["paper"] == 23_000.0 and paper["speedup_cef_aware"]["measured"] > 1
    assert paper["cef_over_box_volume_A2"]["paper"] == 2.10
    assert paper["fit_A3"]["measured"] is None and paper["fit_A3"]["reading"].startswith("Not measured")


def test_allowed_paths_cover_every_variant_of_an_object_union():
    from typing import Annotated, Literal, Union

    from pydantic import BaseModel, Field

    class Single(BaseModel):
        kind: Literal["single"] = "single"

    class Mcu(BaseModel):
        kind: Literal["mcu"] = "mcu"
        interleave: int = 1

    class Spec(BaseModel):
        fault_model: Annotated[Union[Single, Mcu], Field(discriminator="kind")] = Single()
        fit_raw: float | None = None

    assert allowed_axis_paths(Spec) == ["fault_model", "fault_model.kind", "fault_model.interleave", "fit_raw"]


def test_cefsim_study_command(small_bundle, tmp_path, capsys):
    from cefsim.cli import main

    root, files = small_bundle
    spec_file = tmp_path / "study.json"
    spec_file.write_text(json.dumps(SMALL_STUDY))
    assert main(["-q", "study", str(spec_file), "--out", str(tmp_path / "out"), "--cache", str(root / "cache")]) == 0
    assert "4 campaigns (4 distinct)" in capsys.readouterr().out
    for name, data in files.items():
        assert (tmp_path / "out" / name).read_bytes() == data, name
    spec_file.write_text(json.dumps({"base": TINY_BASE, "axes": {"motion_set.gird": [16]}}))
    assert main(["-q", "study", str(spec_file), "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "axes.motion_set.gird" in err and "motion_set.grid" in err


def test_campaigns_sharing_a_phase1_compute_it_once(small_bundle, monkeypatch):
    """The four campaigns have two Phase 1s (A2, A3_scaled): each is computed once, and the
    study's bytes are those of campaigns run on their own (the small_bundle fixture ran them
    the same way; here every campaign's report.json is checked against a lone run)."""
    import cefsim.campaign as campaign
    from cefsim.campaign import report_json_bytes
    from cefsim.local_executor import run_campaign

    root, files = small_bundle
    calls = []
    real = campaign.phase1_shard
    monkeypatch.setattr(campaign, "phase1_shard", lambda *a, **k: calls.append(a[2:4]) or real(*a, **k))
    study = expand_study(SMALL_STUDY)
    again = run_study(study, store=ArtifactStore(root / "cache"))
    assert again == files
    assert len(calls) == 2  # one shard per Phase 1 at 96 motions
    monkeypatch.setattr(campaign, "phase1_shard", real)
    for c in study.unique:
        lone, _ = run_campaign(c.spec, store=ArtifactStore(root / "cache"))
        assert report_json_bytes(lone) == (root / "out" / "campaigns" / c.campaign_id / "report.json").read_bytes()


def test_study_estimate_counts_shared_inputs_once():
    """Three modes of one accelerator share the motion set, the environments, the image
    and Phase 1; two accelerators share only the motion set and environments. The total
    counts each shared step and stored part once, the rows each campaign as if alone."""
    from cefsim import cost

    study = expand_study({"base": TINY_BASE | {"accelerator": "A2"},
                          "axes": {"mode": ["exhaustive", "cef-aware", "uniform"]}})
    estimate = study_estimate(study)
    ests = [cost.estimate(c.spec) for c in study.unique]
    steps = [dict(e.cpu_by_step) for e in ests]
    shared = ("motion_set", "environments", "image", "phase1")
    want = sum(steps[0][k] for k in shared) + sum(v for s in steps for k, v in s.items() if k not in shared)
    total = estimate["total"]
    assert total["cpu_seconds"] == pytest.approx(want)
    assert total["fault_sites"] == ests[0].fault_sites and total["fi_runs"] == sum(e.fi_runs for e in ests)
    parts = [dict(e.stored_by_part) for e in ests]
    kept = ("swept_voxels", "obstacle_voxels", "words", "phase1_rows")
    assert total["stored_bytes"] == sum(parts[0].get(k, 0) for k in kept) + sum(
        v for p in parts for k, v in p.items() if k not in kept)
    assert total["shared_cpu_fraction"] == pytest.approx(1 - want / total["cpu_seconds_unshared"])
    assert total["ideal_wall_seconds"]["4"] == pytest.approx(want / 4)
    # a second accelerator shares the motion set and environments only
    two = study_estimate(expand_study({"base": TINY_BASE, "axes": {"accelerator": ["A2", "A4"]}}))["total"]
    a2, a4 = (dict(cost.estimate(c.spec).cpu_by_step) for c in expand_study(
        {"base": TINY_BASE, "axes": {"accelerator": ["A2", "A4"]}}).unique)
    assert two["cpu_seconds"] == pytest.approx(sum(a2.values()) + sum(a4.values()) - a4["motion_set"] - a4["environments"])

