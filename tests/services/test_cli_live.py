"""Every ``cef`` command against a live service (real cef-api and cef-worker on the
embedded default), and ``cefsim run`` output fit for a log file."""

from __future__ import annotations

import copy
import csv
import io
import json
import os
import subprocess
import sys

import pytest

from services.client.cli import main as cef
from services.launcher import BIN, ROOT, LocalService

from .conftest import watch_phases

SMALL_SPEC = {
    "robot": "jaco2",
    "accelerator": "A2",
    "motion_set": {"poses": 32, "motions": 48, "grid": 16, "seed": 4},
    "environments": {"densities": ["D1", "D2"], "count": 10, "seed": 2},
    "mode": "cef-aware",
}
PHASES = ["queued", "prepare", "phase1", "phase2", "report", "done"]


@pytest.mark.integration
def test_every_cef_command_live(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CEF_DATA_DIR", str(tmp_path))  # cef reads the local key from here
    monkeypatch.delenv("CEF_API_KEY", raising=False)
    env = {"CEF_DATA_DIR": str(tmp_path), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "",
           "CEF_SHARD_MOTIONS": "16", "CEF_BROKER_POLL_INTERVAL": "0.1", "CEF_NUMBA_THREADS": "1"}
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(SMALL_SPEC))
    other = copy.deepcopy(SMALL_SPEC)
    other["motion_set"]["seed"] = 5
    other_file = tmp_path / "other.json"
    other_file.write_text(json.dumps(other))

    with LocalService(env, workers=1, log_dir=tmp_path / "logs") as service:
        url = ["--url", service.url]

        # submit --watch: the id on stdout, one line per phase on stderr, the summary last.
        assert cef([*url, "submit", str(spec_file), "--watch"]) == 0
        out, err = capsys.readouterr()
        campaign_id = out.split()[0]
        assert "succeeded" in out.splitlines()[-1] and campaign_id in out.splitlines()[-1]
        phases = watch_phases(err)
        assert phases[-1] == "done" and phases == sorted(set(phases), key=PHASES.index), err
        assert "\r" not in err and " 0/0" not in err  # no counts before there is anything to count

        assert cef([*url, "status", campaign_id]) == 0
        assert capsys.readouterr().out.startswith(f"{campaign_id}  succeeded")
        assert cef([*url, "list"]) == 0
        assert "(1 of 1)" in capsys.readouterr().out

        # watch a campaign submitted without --watch, from the CLI's own lines.
        assert cef([*url, "submit", str(other_file)]) == 0
        second = capsys.readouterr().out.strip()
        assert cef([*url, "watch", second]) == 0
        out, err = capsys.readouterr()
        assert out.startswith(f"{second}  succeeded") and watch_phases(err)[-1] == "done"

        # report: report.json, one slice, the HTML.
        assert cef([*url, "report", campaign_id]) == 0
        report = json.loads(capsys.readouterr().out)
        assert set(report["densities"]) == {"D1", "D2"} and report["fault_sites"] > 0
        assert cef([*url, "report", campaign_id, "--part", "fit"]) == 0
        fit = json.loads(capsys.readouterr().out)
        assert fit["densities"]["D1"] == report["densities"]["D1"]["fit"] and fit["bits_cdm"] == report["bits_cdm"]
        assert cef([*url, "report", campaign_id, "--html"]) == 0
        html = capsys.readouterr().out
        assert html.lstrip().lower().startswith("<!doctype html") and "</html>" in html
        assert html.count("CEF distribution</h2>") == 1  # the statistics; the figure has its own title
        assert ">True<" not in html and ">False<" not in html and "<td>yes</td>" in html

        # placement: JSON and CSV for one budget.
        assert cef([*url, "placement", campaign_id, "--budget", "0.1"]) == 0
        placement = json.loads(capsys.readouterr().out)
        assert isinstance(placement, dict) and placement, placement
        assert cef([*url, "placement", campaign_id, "--budget", "0.1", "--csv"]) == 0
        rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
        assert rows and set(rows[0]) == {"motion", "address", "bits", "fit"}

        # download: one file, then all of them.
        assert cef([*url, "download", campaign_id, "report.json", "--out", str(tmp_path / "one")]) == 0
        assert json.loads((tmp_path / "one" / "report.json").read_text()) == report
        capsys.readouterr()
        assert cef([*url, "download", campaign_id, "--all", "--out", str(tmp_path / "all")]) == 0
        written = capsys.readouterr().out.split()
        assert len(written) >= 7 and all(os.path.getsize(p) > 0 for p in written)

        # cancel: a fresh campaign goes to cancelled; a finished one is refused (409).
        third_spec = copy.deepcopy(SMALL_SPEC)
        third_spec["motion_set"]["seed"] = 6
        (tmp_path / "third.json").write_text(json.dumps(third_spec))
        assert cef([*url, "submit", str(tmp_path / "third.json")]) == 0
        third = capsys.readouterr().out.strip()
        # Active: delete is refused until it is cancelled.
        assert cef([*url, "delete", third]) == 2
        assert "HTTP 409" in capsys.readouterr().err
        assert cef([*url, "cancel", third]) == 0
        assert capsys.readouterr().out.startswith(f"{third}  cancelled")
        assert cef([*url, "cancel", campaign_id]) == 2
        assert "HTTP 409" in capsys.readouterr().err

        # delete: the cancelled and a finished campaign go; the other finished one stays.
        assert cef([*url, "delete", third]) == 0
        assert capsys.readouterr().out.strip() == f"deleted {third}"
        assert cef([*url, "delete", second]) == 0
        capsys.readouterr()
        assert cef([*url, "status", second]) == 2
        assert "HTTP 404" in capsys.readouterr().err
        assert cef([*url, "list"]) == 0
        listed = capsys.readouterr().out
        assert campaign_id in listed and "(1 of 1)" in listed
        assert cef([*url, "download", campaign_id, "report.json", "--out", str(tmp_path / "again")]) == 0


def _cefsim_run(tmp_path, spec: dict, shards: int, name: str) -> list[str]:
    """``cefsim run`` with stderr to a file (not a terminal); its lines."""
    spec_file = tmp_path / f"{name}.json"
    spec_file.write_text(json.dumps(spec))
    log = tmp_path / f"{name}.log"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p),
           "NUMBA_NUM_THREADS": "1"}
    with open(log, "wb") as err:
        done = subprocess.run([sys.executable, str(BIN / "cefsim"), "run", str(spec_file), "--out",
                               str(tmp_path / name), "--no-cache", "--shards", str(shards)],
                              env=env, stdout=subprocess.DEVNULL, stderr=err, timeout=600)
    text = log.read_text()
    assert done.returncode == 0, text
    assert "\r" not in text
    lines = text.splitlines()
    # pybullet's own import banner, the one line that is not ours.
    assert sum(line.startswith("pybullet build time") for line in lines) <= 1
    return [line for line in lines if not line.startswith("pybullet build time")]


@pytest.mark.integration
def test_cefsim_run_writes_a_line_per_stage_to_a_log(tmp_path):
    """Not a terminal: one line per stage, 3 + 2 x densities, whatever the number of
    shards or motions (the bars' redraws went to the log before), plus pybullet's banner."""
    one = copy.deepcopy(SMALL_SPEC)
    one["environments"]["densities"] = ["D1"]
    lines = _cefsim_run(tmp_path, one, shards=1, name="one")
    assert [line.split(":")[0] for line in lines] == ["motion set", "image", "phase 1", "environments D1", "phase 2 D1"]
    assert all(" done in " in line and line.endswith(" s") for line in lines)

    bigger = copy.deepcopy(SMALL_SPEC)
    bigger["motion_set"] = {"poses": 48, "motions": 96, "grid": 16, "seed": 4}
    bigger["environments"]["densities"] = ["D1", "D2", 5.0]
    lines = _cefsim_run(tmp_path, bigger, shards=6, name="bigger")
    assert len(lines) == 3 + 2 * 3, lines
    assert lines[2].startswith("phase 1: 6 done")
