"""Today's numbers held fixed: small campaigns of every accelerator and mode give the
report.json and bundle files recorded in ``fixtures/`` (see ``make_fixtures.py``).

A change that alters a number on purpose regenerates the fixtures and says why in its
commit; any other difference is a regression."""

from __future__ import annotations

import gzip
import json

import pytest

from .make_fixtures import FIXTURES, SPECS, bundle_digests, run


@pytest.mark.parametrize("name", sorted(SPECS))
def test_campaign_matches_fixture(name):
    files = run(SPECS[name])
    expected_report = gzip.decompress((FIXTURES / f"{name}.report.json.gz").read_bytes())
    if files["report.json"] != expected_report:
        got, want = json.loads(files["report.json"]), json.loads(expected_report)
        differing = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
        pytest.fail(f"report.json of {name} differs from the fixture in keys {differing}")
    assert bundle_digests(files) == json.loads((FIXTURES / f"{name}.digests.json").read_text())
