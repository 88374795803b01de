"""Today's numbers held fixed: small campaigns of every accelerator and mode give the
report.json and bundle files recorded in ``fixtures/`` (see ``make_fixtures.py``).

A change that alters a number on purpose regenerates the fixtures and says why in its
commit; any other difference is a regression.

Bytes are the contract on one machine: same spec, seed and install give the same files
(``test_campaign::test_same_spec_same_bytes_and_shards_do_not_matter``). Across machines numpy and OpenBLAS pick
kernels by the CPU's SIMD level (AVX-512 or AVX2 ``log``/``exp``, dot products), whose
floats differ in the last bits: the fixtures were recorded on an AVX-512 machine, and an
AVX2 machine gives 10 of these 18 report.json files with floats up to 3e-16 apart (and a
root-found interval end of a uniform CEF group 4e-10 apart). So report.json is compared
byte for byte first, and otherwise field by field: every key, string, integer and
boolean equal, floats within ``FLOAT_RTOL``. Every other bundle file is compared by its
digest, exactly."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from .make_fixtures import FIXTURES, SPECS, bundle_digests, run

FLOAT_RTOL = 1e-9  # last-bit differences of CPU-dispatched kernels, far below any reported digit


def float_differences(got, want, path: str = "") -> list[tuple[float, str]]:
    """``(relative difference, path)`` of every float of ``got`` not equal to ``want``'s;
    fails on any other difference (keys, lengths, types, strings, integers)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), f"{path}: keys {sorted(set(got) ^ set(want))}"
        return [d for k in want for d in float_differences(got[k], want[k], f"{path}/{k}")]
    if isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{path}: length {len(got)} != {len(want)}"
        return [d for i, (a, b) in enumerate(zip(got, want)) for d in float_differences(a, b, f"{path}[{i}]")]
    if isinstance(want, float) and isinstance(got, float):
        return [] if got == want else [(abs(got - want) / max(abs(got), abs(want)), path)]
    assert type(got) is type(want) and got == want, f"{path}: {got!r} != {want!r}"
    return []


@pytest.mark.parametrize("name", sorted(SPECS))
def test_campaign_matches_fixture(name, request):
    if "fault_model" in SPECS[name]:
        request.getfixturevalue("a2_event_kernels")  # in a whole-suite run, after warm compiled the event kernels
    files = run(SPECS[name])
    expected_report = gzip.decompress((FIXTURES / f"{name}.report.json.gz").read_bytes())
    digests = bundle_digests(files)
    expected_digests = json.loads((FIXTURES / f"{name}.digests.json").read_text())
    if files["report.json"] != expected_report:
        got, want = json.loads(files["report.json"]), json.loads(expected_report)
        worst = max(float_differences(got, want), default=(0.0, ""))
        assert worst[0] <= FLOAT_RTOL, f"report.json of {name}: {worst[1]} differs by {worst[0]:.3g} (relative)"
        digests.pop("report.json"), expected_digests.pop("report.json")
    assert digests == expected_digests


def test_float_differences_find_what_differs():
    """The field-by-field comparison fails on a changed integer, string or key, and reports
    the largest float difference with its path."""
    want = {"a": [1, 2.0, {"b": "x"}], "c": 0.5}
    assert float_differences(json.loads(json.dumps(want)), want) == []
    (r, where), = float_differences({"a": [1, np.nextafter(2.0, 3.0), {"b": "x"}], "c": 0.5}, want)
    assert where == "/a[1]" and r == pytest.approx(2.0**-52, rel=1e-6)
    for changed in ({"a": [2, 2.0, {"b": "x"}], "c": 0.5}, {"a": [1, 2.0, {"b": "y"}], "c": 0.5},
                    {"a": [1, 2.0, {"b": "x"}]}, {"a": [1, 2.0], "c": 0.5}, {"a": [1, 2, {"b": "x"}], "c": 0.5}):
        with pytest.raises(AssertionError):
            float_differences(changed, want)
