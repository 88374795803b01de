"""Content digests of bundle files (SPEC §11 ``content_sha256``): equal for equal content
whatever build of pyarrow or numpy wrote the bytes, so results can be compared across
installs whose writers differ (a Parquet file's footer names its writer's version).

- Parquet: the schema (``name type nullable`` per field, in order), then per column in
  schema order its row count, the SHA-256 of its values in row order (little-endian
  fixed width, a null as zero) and the SHA-256 of its validity (one byte per row). Row
  groups, pages, compression and statistics do not enter.
- npz: per member in name order its name, dtype (``numpy.dtype.str``), shape and the
  SHA-256 of its values in C order.
- Any other file (report.json, report.html, PNG): the SHA-256 of its bytes, which are
  its content.

Both readers stream: a Parquet file one row group of one column at a time, an npz member
in 16 MiB blocks (the image of jaco2 at G = 64 × A4 is 1 GB).
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.lib import format as npy

BLOCK_BYTES = 16 << 20


def content_sha256(name: str, source: bytes | str | Path | BinaryIO) -> str:
    """Hex content digest of bundle file ``name`` (its kind from the suffix), read from
    bytes, a path or a seekable binary file."""
    if name.endswith(".parquet"):
        return _parquet_digest(_binary(source))
    if name.endswith(".npz"):
        return _npz_digest(_binary(source))
    return bytes_sha256(source)


def content_is_bytes(name: str) -> bool:
    """Whether bundle file ``name``'s content digest is the digest of its bytes."""
    return not name.endswith((".parquet", ".npz"))


def bytes_sha256(source: bytes | str | Path | BinaryIO) -> str:
    """Hex SHA-256 of the bytes of ``source``, read in blocks."""
    digest = hashlib.sha256()
    with _opened(source) as f:
        for block in iter(lambda: f.read(BLOCK_BYTES), b""):
            digest.update(block)
    return digest.hexdigest()


def checksums(files: Mapping[str, bytes | str | Path]) -> dict[str, dict[str, str]]:
    """``{name: {"sha256": of the bytes, "content_sha256": of the content}}`` per file
    (the bundle's ``checksums.json``), names in order; a file whose content is its bytes
    is read once."""
    out = {}
    for name in sorted(files):
        sha = bytes_sha256(files[name])
        content = sha if content_is_bytes(name) else content_sha256(name, files[name])
        out[name] = {"sha256": sha, "content_sha256": content}
    return out


def _binary(source):
    return io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source


class _opened:
    """``with _opened(source) as f``: a path is opened (and closed), bytes wrapped, a file
    object rewound and left open."""

    def __init__(self, source):
        self.source, self.owned = source, isinstance(source, (str, Path))

    def __enter__(self) -> BinaryIO:
        if self.owned:
            self.file = open(self.source, "rb")
        elif isinstance(self.source, (bytes, bytearray)):
            self.file = io.BytesIO(self.source)
        else:
            self.file = self.source
            self.file.seek(0)
        return self.file

    def __exit__(self, *exc) -> None:
        if self.owned:
            self.file.close()


def _parquet_digest(source) -> str:
    import pyarrow.parquet as pq  # deferred: heavy, and only Parquet files need it

    pf = pq.ParquetFile(source)
    schema = pf.schema_arrow
    top = hashlib.sha256(b"parquet\n")
    for field in schema:
        top.update(f"{field.name} {field.type} {field.nullable}\n".encode())
    for column in schema.names:
        values, valid, rows = hashlib.sha256(), hashlib.sha256(), 0
        for group in range(pf.num_row_groups):
            chunk = pf.read_row_group(group, columns=[column]).column(0).combine_chunks()
            rows += len(chunk)
            mask = chunk.is_valid().to_numpy(zero_copy_only=False).astype(np.uint8)
            data = chunk.fill_null(0) if chunk.null_count else chunk
            array = np.ascontiguousarray(data.to_numpy(zero_copy_only=False))
            if array.dtype.hasobject:
                raise ValueError(f"column {column}: only fixed-width columns are bundle content")
            values.update(array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes())
            valid.update(mask.tobytes())
        top.update(f"{column} {rows} {values.hexdigest()} {valid.hexdigest()}\n".encode())
    return top.hexdigest()


def _npz_digest(source) -> str:
    top = hashlib.sha256(b"npz\n")
    with zipfile.ZipFile(source) as archive:
        for member in sorted(archive.namelist()):
            with archive.open(member) as f:
                dtype, shape, fortran = _npy_header(f)
                values = hashlib.sha256()
                if fortran or dtype.hasobject:
                    raise ValueError(f"{member}: only C-order arrays of plain dtypes are bundle content")
                little = dtype.newbyteorder("<")
                left = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
                step = max(dtype.itemsize, BLOCK_BYTES // max(dtype.itemsize, 1) * max(dtype.itemsize, 1))
                while left:
                    block = f.read(min(step, left))
                    if not block:
                        raise ValueError(f"{member}: truncated")
                    left -= len(block)
                    values.update(np.frombuffer(block, dtype).astype(little, copy=False).tobytes()
                                  if dtype.itemsize > 1 and dtype != little else block)
            name = member[:-4] if member.endswith(".npy") else member
            top.update(f"{name} {little.str} {list(shape)} {values.hexdigest()}\n".encode())
    return top.hexdigest()


def _npy_header(f) -> tuple[np.dtype, tuple[int, ...], bool]:
    version = npy.read_magic(f)
    shape, fortran, dtype = (npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0)(f)
    return np.dtype(dtype), tuple(shape), bool(fortran)
