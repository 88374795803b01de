"""``.npz`` archives of the data classes (SPEC §11 files and stored artifacts)."""

from __future__ import annotations

import io


class NpzArchive:
    """``to_bytes``, ``from_bytes`` and ``save`` of a class from its own ``write(binary
    file)`` (``np.savez`` array by array) and ``load(path or binary file)`` (``np.load``):
    every way in and out goes through those two, so a file is never held whole."""

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        self.write(buffer)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes):
        return cls.load(io.BytesIO(data))

    def save(self, path) -> None:
        """Write the archive to ``path`` (the exact name given)."""
        with open(path, "wb") as f:
            self.write(f)


# Every writer option of the SPEC §11 Parquet exports, stated rather than left to the
# installed pyarrow's defaults (these are pyarrow 26's), so that the same content gives
# the same bytes under the lock (requirements/lock.txt). Another pyarrow still writes its
# own version into the footer: compare across installs with cefsim.content.
PARQUET_OPTIONS = {
    "version": "2.6",
    "compression": "snappy",
    "use_dictionary": True,
    "write_statistics": True,
    "data_page_version": "1.0",
    "data_page_size": 1 << 20,
    "store_schema": True,
    "write_page_index": False,
    "write_page_checksum": False,
    "use_compliant_nested_type": True,
}


def parquet_writer(target, schema):
    """A ``pyarrow.parquet.ParquetWriter`` on a path or binary file with
    :data:`PARQUET_OPTIONS`; the caller fixes the row-group size in ``write_table``."""
    import pyarrow.parquet as pq

    return pq.ParquetWriter(target, schema, **PARQUET_OPTIONS)
