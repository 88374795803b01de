"""The in-process campaign: SPEC §11 bundle, determinism, shard invariance, CLI contract."""

import io
import math
import hashlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from cefsim.campaign import report_json_bytes
from cefsim.local_executor import run_campaign
from cefsim.cli import main as cefsim_main
from cefsim.content import content_sha256
from cefsim.spec import parse_spec

SMALL = {
    "robot": "al5d",
    "accelerator": "A2",
    "motion_set": {"poses": 48, "motions": 64, "grid": 16, "seed": 5},
    "environments": {"densities": ["D1", "D3"], "count": 40, "seed": 6},
    "mode": "cef-aware",
    "error_margin": 0.1,
    "seed": 7,
}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    report, results = run_campaign(parse_spec(SMALL), out)
    return out, report, results


def test_bundle_has_every_spec_file_with_spec_keys(small_run):
    out, report, results = small_run
    names = {p.name for p in out.iterdir()}
    assert names == {
        "motion_set.npz", "image-A2.npz", "bits-A2.parquet", "report.json", "report.html",
        "environments-D1.npz", "environments-D3.npz", "checksums.json",
    }
    # checksums.json (SPEC §11): each other file's byte digest and content digest
    sums = json.loads((out / "checksums.json").read_text())
    assert set(sums) == names - {"checksums.json"}
    for name, entry in sums.items():
        data = (out / name).read_bytes()
        assert entry == {"sha256": hashlib.sha256(data).hexdigest(), "content_sha256": content_sha256(name, data)}
    ms = np.load(out / "motion_set.npz")
    assert {"poses", "edges", "swept_indptr", "swept_voxels", "grid", "reach_m", "robot"} <= set(ms.files)
    assert ms["poses"].dtype == np.float64 and ms["edges"].dtype == np.int32
    assert ms["swept_indptr"].dtype == np.int64 and ms["swept_voxels"].dtype == np.int32
    env = np.load(out / "environments-D1.npz")
    assert {"obstacle_indptr", "obstacle_voxels", "density_percent"} <= set(env.files)
    img = np.load(out / "image-A2.npz")
    assert img["words"].dtype == np.uint64 and img["indptr"].dtype == np.int64
    table = pq.read_table(out / "bits-A2.parquet")
    assert table.column_names[:5] == ["motion", "address", "bit", "cef", "cs_volume"]
    assert {"sdc_D1", "sdc_D3"} <= set(table.column_names)
    keys = list(zip(*(table.column(c).to_numpy() for c in ("motion", "address", "bit"))))
    assert keys == sorted(keys)


def test_report_json_has_machine_reader_keys(small_run):
    out, report, _ = small_run
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == json.loads(report_json_bytes(report))
    assert on_disk["spec"] == parse_spec(SMALL).canonical()
    assert on_disk["fault_sites"] > 0 and on_disk["bits_cdm"] > 0
    for label in ("D1", "D3"):
        d = on_disk["densities"][label]
        for key in ("p_sdc", "fit"):
            assert d[key]["ci_low"] <= d[key]["estimate"] <= d[key]["ci_high"]
        assert d["sil"] in (0, 1, 2, 3, 4)
        assert d["fi_runs"] > 0
        assert sum(g["bits"] for g in d["cef_groups"]) == on_disk["fault_sites"]
    assert "<svg" in (out / "report.html").read_text() or "data:image/png" in (out / "report.html").read_text()


def test_same_spec_same_bytes_and_shards_do_not_matter(small_run, tmp_path):
    _, report, _ = small_run
    again, _ = run_campaign(parse_spec(SMALL), None, n_shards=5)
    assert report_json_bytes(again) == report_json_bytes(report)


def test_cli_run_writes_bundle(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SMALL))
    assert cefsim_main(["-q", "run", str(spec), "--out", str(tmp_path / "b"), "--no-cache"]) == 0
    assert (tmp_path / "b" / "report.json").exists()
    assert "SIL" in capsys.readouterr().out


def test_cli_refuses_bad_spec_naming_field(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({**SMALL, "motion_set": {"grid": 20}}))
    assert cefsim_main(["-q", "run", str(spec), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "motion_set.grid" in err and "power of two" in err
    assert "Traceback" not in err


def test_cli_geometry_and_phase1_commands(tmp_path):
    ms = tmp_path / "ms.npz"
    assert cefsim_main(["-q", "motion-set", "--robot", "al5d", "--poses", "32", "--motions", "40",
                        "--grid", "16", "--seed", "1", "--out", str(ms)]) == 0
    env = tmp_path / "env.npz"
    assert cefsim_main(["-q", "environments", "--robot", "al5d", "--grid", "16", "--density", "D2",
                        "--count", "20", "--seed", "1", "--out", str(env)]) == 0
    assert np.load(env)["obstacle_indptr"].shape == (21,)
    out = tmp_path / "p1"
    assert cefsim_main(["-q", "phase1", "--motion-set", str(ms), "--accelerator", "A1", "--out", str(out)]) == 0
    summary = json.loads((out / "phase1-A1.json").read_text())
    assert summary["fault_sites"] == int(np.load(out / "image-A1.npz")["indptr"][-1]) * 12
    assert (out / "bits-A1.parquet").exists()


def test_cli_unknown_robot_is_a_clear_error(tmp_path, capsys):
    code = cefsim_main(["-q", "motion-set", "--robot", "r2d2", "--poses", "8", "--motions", "8",
                        "--grid", "16", "--seed", "1", "--out", str(tmp_path / "x.npz")])
    assert code == 2
    assert "robot" in capsys.readouterr().err


def test_check_spec_refuses_unreachable_density_with_interval():
    from cefsim.campaign import check_spec
    from cefsim.errors import ParameterError

    check_spec(parse_spec(SMALL))
    with pytest.raises(ParameterError) as err:
        check_spec(parse_spec({**SMALL, "environments": {"densities": [0.06], "count": 10}}))
    assert err.value.field == "environments.densities"
    assert "percent" in err.value.allowed and " to " in err.value.allowed


@pytest.mark.parametrize("heuristic", ["cef", "bit_position", "access_frequency", "uniform", "ideal", "box_volume"])
def test_placement_fit_left_is_the_reports_curve_at_its_budget(small_run, heuristic):
    from cefsim.campaign import placement

    _, report, r = small_run
    curve = report["densities"]["D1"]["mitigation"]["curves"][heuristic]
    i = len(curve["fraction"]) // 3
    k = curve["protected_bits"][i]
    spec = r.spec
    result = placement(spec, r.image, r.motion_set, r.phase1, r.plans["D1"], r.counts["D1"], heuristic, int(k))
    assert result["protected_bits"] == k
    assert result["fit_left"] == pytest.approx(curve["fit_left"][i], rel=1e-12, abs=1e-15)
    assert sum(row["bits"] for row in result["rows"]) == k


def test_placement_refuses_unknown_heuristic_naming_the_allowed(small_run):
    from cefsim.campaign import placement
    from cefsim.errors import ParameterError

    _, _, r = small_run
    with pytest.raises(ParameterError) as err:
        placement(r.spec, r.image, r.motion_set, r.phase1, r.plans["D1"], r.counts["D1"], "alphabetical", 0.1)
    assert err.value.field == "heuristic"
    assert "cef" in err.value.allowed and "box_volume" in err.value.allowed


@pytest.mark.parametrize("accelerator", ["A1", "A3"])
def test_cli_phase1_by_parts_equals_the_whole_result(tmp_path, monkeypatch, accelerator):
    """``cefsim phase1`` runs motion range by motion range (bounded memory); its files are
    the bytes the whole, merged result gives, however the motions are split."""
    import io

    from cefsim import phase1 as p1
    from cefsim.accelerators import encode_image
    from cefsim.motion_set import MotionSet

    ms_file = tmp_path / "ms.npz"
    assert cefsim_main(["-q", "motion-set", "--robot", "jaco2", "--poses", "48", "--motions", "70",
                        "--grid", "16", "--seed", "3", "--out", str(ms_file)]) == 0
    monkeypatch.setattr(p1, "PHASE1_BATCH", 16)  # 5 parts
    monkeypatch.setattr(p1, "BITS_ROW_GROUP", 500)  # row groups across part boundaries
    out = tmp_path / "p1"
    assert cefsim_main(["-q", "phase1", "--motion-set", str(ms_file), "--accelerator", accelerator, "--out", str(out)]) == 0
    ms = MotionSet.load(ms_file)
    image = encode_image(accelerator, ms)
    whole = p1.run_phase1(image, ms)
    assert json.loads((out / f"phase1-{accelerator}.json").read_text()) == json.loads(json.dumps(p1.phase1_summary(whole)))
    expected = io.BytesIO()
    p1.write_bits_parquet(expected, whole, image)
    assert (out / f"bits-{accelerator}.parquet").read_bytes() == expected.getvalue()


def _left_at(curve, f):
    """FIT left at protected fraction f, linear between the curve's points (computed here)."""
    xs, ys = curve["fraction"], curve["fit_left"]
    for (x0, y0), (x1, y1) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
        if x0 <= f <= x1:
            return y0 if x1 == x0 else y0 + (y1 - y0) * (f - x0) / (x1 - x0)
    return ys[-1]


def test_report_carries_cef_over_x_per_density_and_per_campaign(small_run):
    out, report, _ = small_run
    per_density = {}
    for label, d in report["densities"].items():
        curves, over = d["mitigation"]["curves"], d["mitigation"]["cef_over"]
        assert set(over) == set(curves) - {"cef"}
        for other, c in over.items():
            # ratio of FIT reductions = (left_X / total_X) / (left_cef / total_cef), by hand
            tc, to = curves["cef"]["fit_left"][0], curves[other]["fit_left"][0]
            ratios = []
            for i in range(1, 100):
                lc, lo = _left_at(curves["cef"], i / 100), _left_at(curves[other], i / 100)
                if lc > 0 and lo > 0:
                    ratios.append((lo / to) / (lc / tc))
            assert c["points"] == len(ratios) and c["grid_points"] == 99
            if ratios:
                assert c["mean"] == pytest.approx(math.exp(sum(map(math.log, ratios)) / len(ratios)), rel=1e-9)
            else:
                assert c["mean"] is None
            lc, lo = _left_at(curves["cef"], 0.1), _left_at(curves[other], 0.1)
            assert c["at"]["0.1"] == (pytest.approx((lo / to) / (lc / tc)) if lc > 0 else None)
            for key, curve in (("cef", curves["cef"]), ("other", curves[other])):
                zero = [f for f, left in zip(curve["fraction"], curve["fit_left"]) if left <= 0]
                assert c["zero_at"][key] == (zero[0] if zero else None)
            per_density.setdefault(other, []).append(c["mean"])
    assert "uniform" in per_density and "bit_position" in per_density
    for other, means in per_density.items():
        finite = [m for m in means if m is not None]
        expect = math.exp(sum(map(math.log, finite)) / len(finite)) if finite else None
        assert report["cef_over"][other]["mean"] == (pytest.approx(expect) if finite else None)
        assert len(report["cef_over"][other]["densities"]) == len(finite)
    page = (out / "report.html").read_text()
    assert "CEF over other heuristics" in page and "geometric mean" in page
