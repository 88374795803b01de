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
boolean equal, floats within ``FLOAT_RTOL``.

Every other bundle file is compared by content with the recorded file itself
(``fixtures/files``): Parquet by schema (names, types, nullability), row count and every
column's values and nulls in row order; npz by member names, dtypes, shapes and values.
Exactly: same code and the locked numpy give the same values. A difference names the
file, the column or member, and the first row or element. Bytes are compared as well,
but only where the installed writer (pyarrow for Parquet, numpy for npz) has the version
the fixture was recorded with: another pyarrow writes other bytes (its version is in the
footer) for the same content. The bundle's ``checksums.json`` is checked against the
files: its ``sha256`` of the bytes, its ``content_sha256`` equal to the recorded file's
content digest (so content digests agree across writer versions)."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

import pyarrow as pa
import pyarrow.parquet as pq

from cefsim.content import content_sha256

from .make_fixtures import FIXTURES, SPECS, bundle_digests, recorded_file, run, writer_of, writer_versions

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


def first_difference(got: np.ndarray, want: np.ndarray) -> int | None:
    """Index of the first element where two equal-length 1-D arrays differ (NaN equals NaN)."""
    same = (got == want) | (np.isnan(got) & np.isnan(want) if got.dtype.kind == "f" else False)
    where = np.flatnonzero(~same)
    return int(where[0]) if where.size else None


def assert_same_parquet(file: str, got: bytes, want: bytes) -> None:
    """Same schema, rows and values, column by column in row order; the message names the
    file, the column and the first differing row."""
    a, b = pq.read_table(pa.BufferReader(got)), pq.read_table(pa.BufferReader(want))
    assert a.schema.equals(b.schema), f"{file}: schema {a.schema} != {b.schema}"
    assert a.num_rows == b.num_rows, f"{file}: {a.num_rows} rows != {b.num_rows}"
    for column in b.column_names:
        x, y = a.column(column).combine_chunks(), b.column(column).combine_chunks()
        valid_x, valid_y = (c.is_valid().to_numpy(zero_copy_only=False) for c in (x, y))
        row = first_difference(valid_x, valid_y)
        assert row is None, f"{file}: column {column} row {row}: null {not valid_x[row]} != {not valid_y[row]}"
        vx, vy = (c.fill_null(0).to_numpy(zero_copy_only=False) for c in (x, y))
        row = first_difference(vx, vy)
        assert row is None, f"{file}: column {column} row {row}: {vx[row]!r} != {vy[row]!r}"


def assert_same_npz(file: str, got: bytes, want: bytes) -> None:
    """Same member names, dtypes, shapes and values; the message names the member and the
    first differing element (flat C-order index)."""
    import io

    with np.load(io.BytesIO(got)) as a, np.load(io.BytesIO(want)) as b:
        assert sorted(a.files) == sorted(b.files), f"{file}: members {sorted(a.files)} != {sorted(b.files)}"
        for member in b.files:
            x, y = a[member], b[member]
            assert (x.dtype, x.shape) == (y.dtype, y.shape), f"{file}: {member} {x.dtype}{x.shape} != {y.dtype}{y.shape}"
            at = first_difference(x.ravel(), y.ravel())
            assert at is None, f"{file}: {member}[{at}] (flat): {x.ravel()[at]!r} != {y.ravel()[at]!r}"


def assert_same_content(file: str, got: bytes, want: bytes) -> None:
    if file.endswith(".parquet"):
        assert_same_parquet(file, got, want)
    elif file.endswith(".npz"):
        assert_same_npz(file, got, want)
    else:
        assert got == want, f"{file}: bytes differ"


@pytest.mark.parametrize("name", sorted(SPECS))
def test_campaign_matches_fixture(name, request):
    if "fault_model" in SPECS[name]:
        request.getfixturevalue("a2_event_kernels")  # in a whole-suite run, after warm compiled the event kernels
    files = run(SPECS[name])
    checksums = json.loads(files.pop("checksums.json"))
    expected_report = gzip.decompress((FIXTURES / f"{name}.report.json.gz").read_bytes())
    recorded = json.loads((FIXTURES / f"{name}.digests.json").read_text())
    if files["report.json"] != expected_report:
        got, want = json.loads(files["report.json"]), json.loads(expected_report)
        worst = max(float_differences(got, want), default=(0.0, ""))
        assert worst[0] <= FLOAT_RTOL, f"report.json of {name}: {worst[1]} differs by {worst[0]:.3g} (relative)"
    assert sorted(files) == sorted(recorded["sha256"])
    digests, installed = bundle_digests(files), writer_versions()
    for file in sorted(set(files) - {"report.json"}):
        want = recorded_file(file, recorded["sha256"][file]).read_bytes()
        assert_same_content(file, files[file], want)
        # Bytes only where this install's writer is the one that recorded them.
        writer = writer_of(file)
        if writer is None or installed[writer] == recorded["writers"][writer]:
            assert digests[file] == recorded["sha256"][file], f"{file}: same content, other bytes from the same writer"
        assert checksums[file] == {"sha256": digests[file], "content_sha256": content_sha256(file, want)}
    assert checksums["report.json"]["sha256"] == digests["report.json"]


def test_content_check_names_file_column_and_row():
    """One changed value in one row of one recorded Parquet file fails the content check,
    and the message names the file, the column and the row; a changed npz element names
    the member and element. The content digest changes with it."""
    import io

    record = json.loads((FIXTURES / "jaco2-A2-exhaustive.digests.json").read_text())
    want = recorded_file("bits-A2.parquet", record["sha256"]["bits-A2.parquet"]).read_bytes()
    table = pq.read_table(pa.BufferReader(want))
    cef = table.column("cef").to_numpy().copy()
    cef[7] += 1
    changed = table.set_column(table.column_names.index("cef"), "cef", pa.array(cef))
    buffer = io.BytesIO()
    pq.write_table(changed, buffer)
    assert_same_parquet("bits-A2.parquet", want, want)
    with pytest.raises(AssertionError, match=r"bits-A2\.parquet: column cef row 7: "):
        assert_same_parquet("bits-A2.parquet", buffer.getvalue(), want)
    assert content_sha256("bits-A2.parquet", buffer.getvalue()) != content_sha256("bits-A2.parquet", want)
    # the same content re-written (another row-group size, no compression) has the same content digest
    again = io.BytesIO()
    pq.write_table(table, again, row_group_size=1000, compression="none")
    assert again.getvalue() != want and content_sha256("bits-A2.parquet", again.getvalue()) == content_sha256(
        "bits-A2.parquet", want)
    assert_same_parquet("bits-A2.parquet", again.getvalue(), want)

    image = recorded_file("image-A2.npz", record["sha256"]["image-A2.npz"]).read_bytes()
    with np.load(io.BytesIO(image)) as archive:
        members = {k: archive[k] for k in archive.files}
    members["words"] = members["words"].copy()
    members["words"][3] ^= np.uint64(1)
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    with pytest.raises(AssertionError, match=r"image-A2\.npz: words\[3\] \(flat\)"):
        assert_same_npz("image-A2.npz", buffer.getvalue(), image)
    assert content_sha256("image-A2.npz", buffer.getvalue()) != content_sha256("image-A2.npz", image)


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
