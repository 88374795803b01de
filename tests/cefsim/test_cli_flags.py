"""The ``cefsim`` flags no other test passes (tests/services/test_census.py finds them):
``--quiet``, ``run --cache/--robot --end-link``, ``study --shards/--no-cache``,
``estimate --layout sharded --shard-motions --max-shards``, and ``--end-link`` of
``motion-set``, ``environments`` and ``robot check``. In process, on tiny specs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cefsim.cli import main as cefsim_main
from tests.cefsim.robot_files import arm_zip

TINY = {
    "robot": "jaco2",
    "accelerator": "A2",
    "motion_set": {"poses": 32, "motions": 48, "grid": 16, "seed": 4},
    "environments": {"densities": ["D1"], "count": 8, "seed": 2},
    "mode": "cef-aware",
}


@pytest.fixture
def arm(tmp_path, monkeypatch):
    monkeypatch.setenv("CEFSIM_ROBOT_DIR", str(tmp_path / "robots"))
    path = tmp_path / "arm.zip"
    path.write_bytes(arm_zip())
    return path


def _robot_id(capsys, *args: str) -> str:
    assert cefsim_main(["robot", "check", *args]) == 0
    out = capsys.readouterr().out
    return next(line.split()[1] for line in out.splitlines() if line.startswith("id "))


def test_end_link_of_robot_check_motion_set_and_environments(arm, tmp_path, capsys):
    whole = _robot_id(capsys, str(arm))
    assert cefsim_main(["robot", "check", str(arm), "--end-link", "slider"]) == 0
    out = capsys.readouterr().out
    short = next(line.split()[1] for line in out.splitlines() if line.startswith("id "))
    assert "dof     3" in out and "joints  shoulder elbow slide\n" in out and short != whole

    assert cefsim_main(["-q", "motion-set", "--robot", str(arm), "--end-link", "slider", "--poses", "8",
                        "--motions", "6", "--grid", "16", "--out", str(tmp_path / "ms.npz")]) == 0
    with np.load(tmp_path / "ms.npz") as z:
        assert str(z["robot"]) == short and z["joints"].tolist() == ["shoulder", "elbow", "slide"]
        assert z["poses"].shape == (8, 3)
    assert cefsim_main(["-q", "environments", "--robot", str(arm), "--end-link", "slider", "--grid", "16",
                        "--density", "D1", "--count", "3", "--out", str(tmp_path / "env.npz")]) == 0
    with np.load(tmp_path / "env.npz") as z:
        assert str(z["robot"]) == short and len(z["obstacle_indptr"]) == 4
    capsys.readouterr()


def test_run_with_a_robot_file_end_link_and_a_cache(arm, tmp_path, capsys):
    """``run --robot FILE --end-link L`` runs on that chain; ``--cache DIR`` fills DIR and
    a second run from it gives the same bytes; ``--quiet`` (and ``-q``) print no progress."""
    short = _robot_id(capsys, str(arm), "--end-link", "slider")
    spec = {k: v for k, v in TINY.items() if k != "robot"}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    cache = tmp_path / "cache"
    assert cefsim_main(["--quiet", "run", str(tmp_path / "spec.json"), "--robot", str(arm), "--end-link", "slider",
                        "--out", str(tmp_path / "a"), "--cache", str(cache)]) == 0
    out, err = capsys.readouterr()
    assert "bundle written to" in out and err == ""
    with np.load(tmp_path / "a" / "motion_set.npz") as z:
        assert str(z["robot"]) == short
    assert any(cache.rglob("*")), "the cache folder stayed empty"
    (tmp_path / "spec.json").write_text(json.dumps({**spec, "robot": short}))
    assert cefsim_main(["-q", "run", str(tmp_path / "spec.json"), "--robot", str(arm), "--end-link", "slider",
                        "--out", str(tmp_path / "b"), "--cache", str(cache)]) == 0
    assert (tmp_path / "b" / "report.json").read_bytes() == (tmp_path / "a" / "report.json").read_bytes()
    # --robot must agree with the spec's robot: the whole chain is another robot.
    assert cefsim_main(["-q", "run", str(tmp_path / "spec.json"), "--robot", str(arm),
                        "--out", str(tmp_path / "c"), "--cache", str(cache)]) == 2
    assert "robot" in capsys.readouterr().err


def test_study_with_shards_and_no_cache(tmp_path, capsys, monkeypatch):
    """``study --shards N --no-cache``: the same report.json as a run with the default
    sharding and a cache, and nothing written to the cache ($CEFSIM_CACHE_DIR)."""
    base = {k: v for k, v in TINY.items() if k != "accelerator"}
    (tmp_path / "study.json").write_text(json.dumps({"name": "one", "base": base, "axes": {"accelerator": ["A2"]}}))
    monkeypatch.setenv("CEFSIM_CACHE_DIR", str(tmp_path / "env-cache"))
    assert cefsim_main(["-q", "study", str(tmp_path / "study.json"), "--out", str(tmp_path / "a"),
                        "--shards", "3", "--no-cache"]) == 0
    assert "1 campaigns (1 distinct)" in capsys.readouterr().out
    assert not (tmp_path / "env-cache").exists()
    assert cefsim_main(["-q", "study", str(tmp_path / "study.json"), "--out", str(tmp_path / "b"),
                        "--cache", str(tmp_path / "cache")]) == 0
    capsys.readouterr()
    for name in ("report.json", "table.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_estimate_layout_and_shard_options(tmp_path, capsys):
    """Estimated only (nothing runs), on a spec where the shard options change the busiest
    process's peak: one shard of all 4096 motions holds more than the default's eight."""
    from cefsim import cost
    from cefsim.spec import parse_spec

    spec = {**TINY, "accelerator": "A1", "motion_set": {"poses": 1024, "motions": 4096, "grid": 32, "seed": 4},
            "environments": {"densities": ["D1"], "count": 300, "seed": 2}}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    assert cefsim_main(["estimate", str(tmp_path / "spec.json")]) == 0
    default = json.loads(capsys.readouterr().out)
    assert cefsim_main(["estimate", str(tmp_path / "spec.json"), "--layout", "sharded",
                        "--shard-motions", "4096", "--max-shards", "64"]) == 0
    one = json.loads(capsys.readouterr().out)
    expected = cost.estimate(parse_spec(spec), layout="sharded", shard_motions=4096, max_shards=64).to_dict()
    assert one == json.loads(json.dumps(expected)) and one["peak_layout"] == "sharded"
    assert one["peak_bytes"] > default["peak_bytes"]
    # --max-shards caps the count: 8 motions a shard, at most one shard, is the same one shard.
    assert cefsim_main(["estimate", str(tmp_path / "spec.json"), "--shard-motions", "8", "--max-shards", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["peak_bytes"] == one["peak_bytes"]
