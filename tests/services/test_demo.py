"""``make demo`` (``python -m services.demo``): the embedded service end to end — real
``cef-api`` and ``cef-worker`` processes on SQLite with the SQLite broker (no Redis), a
campaign submitted over HTTP and watched, the FIT/SIL summary printed and the bundle
downloaded. Run here on a tiny spec (``--spec``); ``make demo`` runs the default one
(timed by hand in the issue notes: about 4 minutes on a fresh clone, install included)."""

from __future__ import annotations

import json

import pytest

from services.demo import DEMO_SPEC, main

from .conftest import TINY_SPEC

pytestmark = pytest.mark.integration


def test_demo_runs_a_campaign_on_the_embedded_default(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(TINY_SPEC))
    data = tmp_path / "cef"
    assert main(["--data-dir", str(data), "--workers", "1", "--spec", str(spec)]) == 0
    out = capsys.readouterr().out
    assert "on the embedded default" in out and "/v1/openapi.json" in out and "/docs" not in out
    bundle = next(data.glob("campaign-*"))
    report = json.loads((bundle / "report.json").read_text())
    assert report["spec"]["robot"] == TINY_SPEC["robot"] and report["spec"]["accelerator"] == TINY_SPEC["accelerator"]
    for label, density in report["densities"].items():  # the summary table has a row per density
        assert any(line.split()[:1] == [label] and f"{density['sil']:>4}" in line for line in out.splitlines()), label
    assert {"report.json", "report.html", "checksums.json"} <= {p.name for p in bundle.iterdir()}
    assert (data / "cef.sqlite").exists() and (data / "broker.sqlite").exists()
    assert out.rstrip().endswith("stopped cef-api and cef-worker")


def test_the_default_demo_spec_is_admitted(tmp_path):
    """What ``make demo`` submits passes the spec's checks and the default budgets."""
    from cefsim import cost
    from cefsim.reachability import check_spec
    from cefsim.spec import parse_spec

    spec = parse_spec(DEMO_SPEC)
    check_spec(spec)
    cost.admit(cost.estimate(spec), cost.DEFAULT_BUDGETS)
