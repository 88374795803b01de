"""``.npz`` archives of the data classes (SPEC §11 files and stored artifacts), and the
Parquet writer options of the SPEC §11 exports."""

from __future__ import annotations

import dataclasses
import io
import typing
from functools import cache

import numpy as np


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


def array(dtype, ndim: int = 1, **field_options):
    """A dataclass field holding a numpy array of ``dtype`` and ``ndim`` dimensions for
    :class:`NpzRecord` (cast to ``dtype`` when written, checked when read)."""
    return dataclasses.field(metadata={"npz": (np.dtype(dtype), ndim)}, **field_options)


_SCALARS = {int: np.int64, float: np.float64, bool: np.bool_, str: np.str_}


@cache
def _schema(cls) -> tuple[tuple[str, str, object, dataclasses.Field], ...]:
    """``(name, kind, detail, field)`` per field of an :class:`NpzRecord` dataclass:
    kind ``array`` (detail ``(dtype, ndim)``), ``scalar`` (the Python type), ``ints``
    (a tuple or list of ints: detail the container), ``strs`` (a tuple of str) or
    ``record`` (a nested NpzRecord)."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        origin = typing.get_origin(hint)
        if "npz" in f.metadata:
            out.append((f.name, "array", f.metadata["npz"], f))
        elif hint in _SCALARS:
            out.append((f.name, "scalar", hint, f))
        elif origin in (tuple, list) and all(a in (int, Ellipsis) for a in typing.get_args(hint)):
            out.append((f.name, "ints", origin, f))
        elif origin is tuple and all(a in (str, Ellipsis) for a in typing.get_args(hint)):
            out.append((f.name, "strs", origin, f))
        elif isinstance(hint, type) and issubclass(hint, NpzRecord):
            out.append((f.name, "record", hint, f))
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: {hint} has no npz form (an array field needs archive.array)")
    return tuple(out)


def _declared(kind: str, detail) -> tuple[np.dtype, int, str | None]:
    """``(dtype, ndim, accepted dtype kinds or None for exactly dtype)`` of a member."""
    if kind == "array":
        return detail[0], detail[1], None
    if kind == "scalar":
        return np.dtype(_SCALARS[detail]), 0, {int: "iu", str: "U"}.get(detail)
    if kind == "ints":
        return np.dtype(np.int64), 1, None
    if kind == "strs":
        return np.dtype(np.str_), 1, "U"
    return np.dtype(np.uint8), 1, None


class NpzRecord:
    """``to_bytes``/``from_bytes`` of a dataclass, one npz member per field in field
    order: arrays (:func:`array`) cast to their declared dtype; ``int``/``float``/``bool``/
    ``str`` as 0-d members (an int as int64, or uint64 at 2^63 and above); a tuple or list
    of ints as an int64 vector, a tuple of str as a str vector; a nested record as its own
    bytes (uint8). Reading checks each member's dtype and dimensions against the
    declaration and raises ``ValueError`` naming the field; a missing member takes the
    field's default, members of no field are ignored (``to_bytes(**extra)`` adds them)."""

    def to_bytes(self, **extra: np.ndarray) -> bytes:
        members = {}
        for name, kind, detail, _ in _schema(type(self)):
            value = getattr(self, name)
            if kind == "array":
                members[name] = np.asarray(value).astype(detail[0], copy=False)
            elif kind == "scalar":
                members[name] = np.array(value, dtype=np.uint64 if detail is int and value >= 1 << 63 else _SCALARS[detail])
            elif kind == "ints":
                members[name] = np.array(list(value), dtype=np.int64)
            elif kind == "strs":
                members[name] = np.array(list(value), dtype=np.str_)
            else:
                members[name] = np.frombuffer(value.to_bytes(), dtype=np.uint8)
        buffer = io.BytesIO()
        np.savez(buffer, **members, **extra)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes):
        values = {}
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            for name, kind, detail, f in _schema(cls):
                if name not in z.files:
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                        raise ValueError(f"{cls.__name__}: no member {name!r}")
                    continue  # a field added since: its default
                a = z[name]
                want, ndim, kinds = _declared(kind, detail)
                if (a.dtype.kind not in kinds if kinds else a.dtype != want) or a.ndim != ndim:
                    raise ValueError(f"{cls.__name__}.{name}: stored {a.dtype} with {a.ndim} dimensions, "
                                     f"declared {want} with {ndim}")
                if kind == "array":
                    values[name] = a
                elif kind == "scalar":
                    values[name] = detail(a.item())
                elif kind == "ints":
                    values[name] = detail(int(v) for v in a)
                elif kind == "strs":
                    values[name] = tuple(str(v) for v in a)
                else:
                    values[name] = detail.from_bytes(a.tobytes())
        return cls(**values)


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
    import pyarrow.parquet as pq  # deferred: heavy, only the exports need it

    return pq.ParquetWriter(target, schema, **PARQUET_OPTIONS)
