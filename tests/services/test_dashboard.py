"""The dashboard's files as the API serves them (in process): open without a key while the
data stays behind it, not API operations, nothing served but the page's own files.
The page itself is tested in Chromium: test_dashboard_browser.py."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from services.api.routes.dashboard import STATIC_DIR, static_files


@pytest.fixture(scope="module")
def anonymous(unit_env):
    """A client without a key, on a service where keys exist."""
    from services.api.main import app

    with TestClient(app, raise_server_exceptions=False) as test_client:
        yield test_client


def test_page_and_its_files_need_no_key_but_data_does(anonymous):
    page = anonymous.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "script-src 'self'" in page.headers["content-security-policy"]
    assert page.headers["x-content-type-options"] == "nosniff"
    # Every file the page and its modules refer to is served, with its type, without a key.
    referenced = set(re.findall(r'(?:src|href)="/dashboard/([^"]+)"', page.text))
    for module in STATIC_DIR.glob("*.js"):
        referenced |= set(re.findall(r'from "\./([^"]+)"', module.read_text()))
    assert referenced == set(static_files()) - {"index.html"}
    types = {".js": "text/javascript", ".css": "text/css"}
    for name in referenced:
        response = anonymous.get(f"/dashboard/{name}")
        assert response.status_code == 200, name
        assert response.headers["content-type"].startswith(types[name[name.rindex("."):]]), name
        assert response.content == (STATIC_DIR / name).read_bytes()
    assert anonymous.get("/v1/campaigns").status_code == 401


@pytest.mark.parametrize("path", ["/dashboard/nope.js", "/dashboard/..%2Froutes%2Fdashboard.py",
                                  "/dashboard/%2E%2E%2F%2E%2E%2Fconfig.py", "/dashboard/", "/dashboard/app.js/x"])
def test_only_the_page_files_are_served(anonymous, path):
    response = anonymous.get(path)
    assert response.status_code == 404
    assert response.json()["detail"][0]["field"] == "path"


def test_not_in_the_openapi(anonymous):
    paths = anonymous.get("/v1/openapi.json").json()["paths"]
    assert paths and all(p.startswith("/v1/") for p in paths)


def test_the_files_are_package_data():
    """pyproject ships every dashboard file in the wheel (no build step anywhere)."""
    import tomllib
    from fnmatch import fnmatch

    from services.launcher import ROOT

    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["services.api"]
    for name in static_files():
        assert any(fnmatch(f"dashboard/{name}", g) for g in globs), name


NODE = shutil.which("node")
MCU_SPEC = {
    "robot": "al5d", "accelerator": "A2", "mode": "cef-aware", "error_margin": 0.1, "seed": 7,
    "motion_set": {"poses": 48, "motions": 64, "grid": 16, "seed": 5},
    "environments": {"densities": ["D1", "D2"], "count": 40, "seed": 6},
    "fault_model": {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": 2},
}


def _mcu_tables(report_path: Path):
    """mcu.js's ``mcuTables`` of a report.json file, run in node (the module has no DOM)."""
    script = (f'import {{ mcuTables }} from "{(STATIC_DIR / "mcu.js").as_uri()}";\n'
              'import { readFileSync } from "node:fs";\n'
              'console.log(JSON.stringify(mcuTables(JSON.parse(readFileSync(process.argv[1], "utf8")))));')
    done = subprocess.run([NODE, "--input-type=module", "-e", script, str(report_path)], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout)


@pytest.mark.skipif(NODE is None, reason="node is not installed (the page's mcu tables are plain ES modules run in node)")
def test_mcu_section_tables_carry_the_reports_mcu_figures(tmp_path):
    """The campaign page's multi-cell upset section (mcu.js) on a real mcu campaign's
    report.json: the fault model, single-bit vs MCU FIT and SIL, DUE FIT and SEC-DED per
    density, and the FIT term of every event size; nothing for a single-bit report."""
    from cefsim.local_executor import run_campaign
    from cefsim.spec import parse_spec

    spec = parse_spec(MCU_SPEC)
    run_campaign(spec, tmp_path / "mcu", n_shards=1)
    report = json.loads((tmp_path / "mcu" / "report.json").read_text())
    tables = _mcu_tables(tmp_path / "mcu" / "report.json")
    assert tables["faultModel"]["sizes"] == MCU_SPEC["fault_model"]["sizes"]
    assert tables["faultModel"]["interleave"] == 2
    assert tables["faultModel"]["text"] == "sizes 1: 90 %, 2: 8 %, 3: 2 % · interleave 2"
    rows = {row[0]: dict(zip(tables["comparison"]["head"], row)) for row in tables["comparison"]["rows"]}
    assert list(rows) == ["D1", "D2"]
    for label, row in rows.items():
        m = report["densities"][label]["mcu"]
        assert row["FIT single bit"] == m["single_bit"]["fit"] != m["fit"]
        assert row["FIT MCU"] == m["fit"] == report["densities"][label]["fit"]  # the headline figure is the MCU one
        assert (row["SIL single"], row["SIL MCU"]) == (m["single_bit"]["sil"], m["sil"])
        assert row["DUE FIT"] == m["due"]["fit"] > 0  # size-3 events put two cells in a word at I = 2
        assert row["SEC-DED: SDC FIT"] == m["ecc"]["without_interleaving"]["sdc_fit"]
        assert row["SEC-DED + interleave: SDC FIT"] == {"estimate": 0.0, "ci_low": 0.0, "ci_high": 0.0}
        assert row["event FI runs"] == m["fi_runs"] and row["event sites"] == m["fi_runs_phase1"]
    assert tables["comparison"]["interleaved"] == 4
    by_size = tables["bySize"]
    assert [(r[0], r[1]) for r in by_size["rows"]] == [(d, k) for d in ("D1", "D2") for k in (1, 2, 3)]
    for label, k, share, events, rows_k, measured, p, fit in by_size["rows"]:
        m = report["densities"][label]["mcu"]
        assert share == {1: "90 %", 2: "8 %", 3: "2 %"}[k]
        assert p == m["p_sdc_by_size"][str(k)] and (events, rows_k) == (p["events"], p["rows"])
        assert measured == ("single-bit analysis" if k == 1 else p["measured"])
        assert fit == m["fit_by_size"][str(k)]
    # the terms add up to the MCU FIT of each density
    for label in rows:
        total = sum(r[7]["estimate"] for r in by_size["rows"] if r[0] == label)
        assert total == pytest.approx(report["densities"][label]["fit"]["estimate"], rel=1e-9)
    single = {**MCU_SPEC, "fault_model": {"kind": "single"}, "environments": {**MCU_SPEC["environments"], "densities": ["D1"]}}
    run_campaign(parse_spec(single), tmp_path / "single", n_shards=1)
    assert _mcu_tables(tmp_path / "single" / "report.json") is None
