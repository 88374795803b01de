"""cefsim.content: content digests of bundle files (SPEC §11 ``content_sha256``) follow the
content and nothing else: the same values written with other row groups, compression,
statistics or member order digest alike; any changed value, null, type, name, shape or
order digests differently."""

from __future__ import annotations

import hashlib
import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cefsim.archive import PARQUET_OPTIONS, parquet_writer
from cefsim.content import checksums, content_sha256


def _table(n: int = 5000) -> pa.Table:
    rng = np.random.default_rng(4)
    sdc = rng.integers(0, 9, n)
    return pa.table({
        "motion": pa.array(np.arange(n, dtype=np.int32) // 16),
        "cef": pa.array(rng.integers(0, 50, n).astype(np.int32)),
        "sdc_D1": pa.array(sdc, mask=sdc == 3),
        "bit_cef": pa.array(rng.random(n)),
    })


def _parquet(table: pa.Table, **options) -> bytes:
    buffer = io.BytesIO()
    pq.write_table(table, buffer, **options)
    return buffer.getvalue()


def test_parquet_digest_ignores_layout_and_follows_values():
    table = _table()
    base = _parquet(table)
    digest = content_sha256("bits-A1.parquet", base)
    for layout in ({"row_group_size": 777}, {"compression": "none"}, {"compression": "zstd", "write_statistics": False},
                   {"use_dictionary": False, "data_page_size": 4096}):
        other = _parquet(table, **layout)
        assert other != base and content_sha256("bits-A1.parquet", other) == digest, layout
    cef = table.column("cef").to_numpy().copy()
    cef[4999] += 1
    changed = [
        table.set_column(1, "cef", pa.array(cef)),                                         # one value
        table.set_column(2, "sdc_D1", table.column("sdc_D1").fill_null(0)),                # nulls become 0
        table.rename_columns(["motion", "cef", "sdc_D2", "bit_cef"]),                      # a name
        table.set_column(1, "cef", table.column("cef").cast(pa.int64())),                  # a type
        table.select(["cef", "motion", "sdc_D1", "bit_cef"]),                              # column order
        table.slice(0, 4999),                                                              # a row fewer
        table.take(np.r_[1, 0, 2:5000]),                                                   # row order
    ]
    digests = {content_sha256("bits-A1.parquet", _parquet(t)) for t in changed}
    assert len(digests) == len(changed) and digest not in digests


def test_our_writer_states_every_option_and_keeps_bytes_per_content():
    """``parquet_writer`` passes PARQUET_OPTIONS (this pyarrow accepts each); the same
    table written twice gives the same bytes, and the content digest of pyarrow's
    defaults' file."""
    table = _table()
    outs = []
    for _ in range(2):
        buffer = io.BytesIO()
        writer = parquet_writer(buffer, table.schema)
        writer.write_table(table, row_group_size=1 << 20)
        writer.close()
        outs.append(buffer.getvalue())
    assert outs[0] == outs[1]
    assert content_sha256("x.parquet", outs[0]) == content_sha256("x.parquet", _parquet(table))
    assert pq.ParquetFile(io.BytesIO(outs[0])).metadata.row_group(0).column(0).compression == "SNAPPY"
    assert PARQUET_OPTIONS["compression"] == "snappy" and PARQUET_OPTIONS["version"] == "2.6"


def _npz(compressed: bool = False, **arrays) -> bytes:
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return buffer.getvalue()


def test_npz_digest_ignores_compression_and_member_order_and_follows_values():
    words = np.arange(40, dtype=np.uint64) * 977
    arrays = {"words": words, "indptr": np.array([0, 10, 40], np.int64), "robot": np.array("jaco2")}
    digest = content_sha256("image-A1.npz", _npz(**arrays))
    reordered = dict(reversed(list(arrays.items())))
    assert content_sha256("image-A1.npz", _npz(True, **reordered)) == digest
    flipped = words.copy()
    flipped[7] ^= np.uint64(1 << 63)
    changed = [
        arrays | {"words": flipped},
        arrays | {"words": words.astype(np.int64)},
        arrays | {"words": words.reshape(4, 10)},
        arrays | {"robot": np.array("jaco3")},
        {"word": words, "indptr": arrays["indptr"], "robot": arrays["robot"]},
    ]
    digests = {content_sha256("image-A1.npz", _npz(**a)) for a in changed}
    assert len(digests) == len(changed) and digest not in digests


def test_npz_digest_streams_members_larger_than_a_block(monkeypatch):
    import cefsim.content as content

    values = np.random.default_rng(1).integers(0, 2**40, 100_003)
    whole = content_sha256("m.npz", _npz(v=values))
    monkeypatch.setattr(content, "BLOCK_BYTES", 4096)  # 196 blocks, the last one short
    assert content_sha256("m.npz", _npz(v=values)) == whole


def test_other_files_digest_their_bytes_and_checksums_lists_both(tmp_path):
    report = b'{"a": 1}\n'
    assert content_sha256("report.json", report) == hashlib.sha256(report).hexdigest()
    (tmp_path / "bits-A1.parquet").write_bytes(_parquet(_table(10)))
    sums = checksums({"report.json": report, "bits-A1.parquet": tmp_path / "bits-A1.parquet"})
    assert list(sums) == ["bits-A1.parquet", "report.json"]
    data = (tmp_path / "bits-A1.parquet").read_bytes()
    assert sums["bits-A1.parquet"] == {"sha256": hashlib.sha256(data).hexdigest(),
                                       "content_sha256": content_sha256("bits-A1.parquet", data)}
    assert sums["report.json"]["content_sha256"] == sums["report.json"]["sha256"]


def test_object_columns_are_refused():
    with pytest.raises(ValueError, match="fixed-width"):
        content_sha256("x.parquet", _parquet(pa.table({"s": ["a", "b"]})))
