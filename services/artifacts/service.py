"""Read and write content-keyed artifacts; decoded objects are cached per process
(artifacts never change under a key, so the cache cannot go stale)."""

from __future__ import annotations

import hashlib
import logging
import io
import json
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from threading import Lock
from typing import TypeVar

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..config import get_settings, private_folder, private_open
from ..database import session_scope
from .models import Artifact

T = TypeVar("T")
log = logging.getLogger("cef.artifacts")


@dataclass(frozen=True, eq=False)
class Array:
    """A bare numpy array stored as an artifact (``.npy`` bytes, no pickle)."""

    values: np.ndarray

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        np.save(buffer, self.values, allow_pickle=False)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Array":
        return cls(np.load(io.BytesIO(data), allow_pickle=False))

@dataclass(frozen=True, eq=False)
class Json:
    """A JSON document stored as an artifact."""

    value: dict

    def to_bytes(self) -> bytes:
        return json.dumps(self.value, allow_nan=False, separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Json":
        return cls(json.loads(data))


_cache: OrderedDict[str, tuple[object, int]] = OrderedDict()  # key → (object, bytes)
_cache_lock = Lock()


def footprint(obj: object, stored: int = 0) -> int:
    """Bytes an artifact holds in memory: its numpy arrays (attributes, and arrays in
    lists, tuples and dicts among them, two levels deep), at least ``stored``."""

    def arrays(value, depth: int) -> int:
        if isinstance(value, np.ndarray):
            return value.nbytes
        if depth == 0:
            return 0
        if isinstance(value, dict):
            value = list(value.values())
        elif hasattr(value, "__dict__") or hasattr(value, "__slots__"):
            names = getattr(value, "__slots__", None) or list(vars(value))
            value = [getattr(value, name, None) for name in names]
        if isinstance(value, (list, tuple)):
            return sum(arrays(v, depth - 1) for v in value)
        return 0

    return max(int(stored), arrays(obj, 3))


def _remember(key: str, obj: object, stored: int) -> None:
    """Keep ``obj`` unless it alone exceeds the byte budget; evict the least recently
    used beyond ``CEF_ARTIFACT_CACHE`` entries or ``CEF_ARTIFACT_CACHE_BYTES``."""
    settings = get_settings()
    size = footprint(obj, stored)
    with _cache_lock:
        _cache.pop(key, None)
        if size > settings.artifact_cache_bytes:
            return
        _cache[key] = (obj, size)
        total = sum(n for _, n in _cache.values())
        while len(_cache) > settings.artifact_cache or total > settings.artifact_cache_bytes:
            total -= _cache.popitem(last=False)[1][1]


def cached_bytes() -> int:
    """Bytes the cache holds now (its budget: ``CEF_ARTIFACT_CACHE_BYTES``)."""
    with _cache_lock:
        return sum(n for _, n in _cache.values())


def exists(*, db_session: Session, key: str) -> bool:
    return db_session.scalar(select(Artifact.key).where(Artifact.key == key)) is not None


def load(key: str, kind: type[T], *, cache: bool = True) -> T | None:
    """The artifact under ``key`` decoded with ``kind.from_bytes``, or None; ``cache=False``
    neither reads nor fills the process's cache (documents served once, e.g. by the API).

    A cached artifact is returned only while its row exists (one primary-key lookup):
    deleting a campaign removes artifacts in another process, and a worker that kept
    using its cached copy would never store it again for the campaigns that follow."""
    with _cache_lock:
        hit = _cache[key][0] if cache and key in _cache else None
    if hit is not None:
        with session_scope() as db_session:
            alive = exists(db_session=db_session, key=key)
        with _cache_lock:
            if alive:
                if key in _cache:
                    _cache.move_to_end(key)
                return hit  # type: ignore[return-value]
            _cache.pop(key, None)
        return None
    with session_scope() as db_session:
        row = db_session.execute(select(Artifact.data, Artifact.path, Artifact.size).where(Artifact.key == key)).one_or_none()
    if row is None:
        return None
    data, path, size = row
    file = None if path is None else get_settings().files_root / path
    if file is not None and not file.exists():  # a file store wiped or not shared: rebuilt and stored again
        log.warning("artifact %s: its file %s is missing; read as not stored", key, path)
        return None
    if file is None:
        obj = kind.from_bytes(data)
    elif hasattr(kind, "load"):  # a streaming kind reads its file array by array
        obj = kind.load(file)
    else:
        obj = kind.from_bytes(file.read_bytes())
    if cache:
        _remember(key, obj, size)
    return obj


def save(key: str, obj: object, *, cache: bool = True) -> None:
    """Store ``obj`` under ``key`` unless someone already did (same bytes): in the row, or
    above ``CEF_INLINE_FILE_BYTES`` in the file store (:func:`_blob`); ``cache=False`` keeps
    it out of the process's cache (large parts read once each)."""
    with session_scope() as db_session:
        row = db_session.execute(select(Artifact.path).where(Artifact.key == key)).one_or_none()
    size = None
    if row is not None and row.path is not None and not (get_settings().files_root / row.path).exists():
        _blob(key, obj, to_file=True)  # its row outlived its file: the same bytes again, at the same path
    elif row is None:
        data, path, size = _blob(key, obj)
        try:
            with session_scope() as db_session:
                if not exists(db_session=db_session, key=key):
                    db_session.add(Artifact(key=key, kind=type(obj).__name__, size=size, data=data, path=path))
        except IntegrityError:
            pass  # a concurrent worker stored the same content first (its file, if any, is the same bytes)
    if cache:
        _remember(key, obj, size or 0)


ARTIFACTS = "artifacts"  # folder of the file store holding large artifacts


def artifact_path(key: str) -> str:
    """Relative path of artifact ``key`` in the file store (keys hold ``/``: named by their hash)."""
    return f"{ARTIFACTS}/{hashlib.sha256(key.encode()).hexdigest()}.bin"


def _blob(key: str, obj, to_file: bool = False) -> tuple[bytes | None, str | None, int]:
    """``(data, path, size)`` of ``obj`` for its row: its bytes, or — above
    ``CEF_INLINE_FILE_BYTES``, or always with ``to_file`` — the file store path it was
    written to (temporary name, then renamed). Kinds with ``write(file)`` (image, motion
    set, environments) stream into the file; the others are encoded with ``to_bytes``
    first."""
    settings = get_settings()
    write = getattr(obj, "write", None)
    if write is None:
        data = obj.to_bytes()
        if len(data) <= settings.inline_file_bytes and not to_file:
            return data, None, len(data)
        write = lambda f: f.write(data)  # noqa: E731
    relative = artifact_path(key)
    final = settings.files_root / relative
    private_folder(final.parent)
    tmp = final.with_name(f".{final.stem}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with private_open(tmp) as f:
            write(f)
        size = tmp.stat().st_size
        if size <= settings.inline_file_bytes and not to_file:
            return tmp.read_bytes(), None, size
        os.replace(tmp, final)
        return None, relative, size
    finally:
        tmp.unlink(missing_ok=True)


def stored_paths(*, db_session: Session, condition) -> list[str]:
    """File store paths of the artifacts matching ``condition`` (before deleting their rows)."""
    return list(db_session.scalars(select(Artifact.path).where(condition, Artifact.path.is_not(None))))


def remove_files(paths) -> None:
    """Delete artifacts' files from the store (their rows are gone)."""
    root = get_settings().files_root
    for path in paths:
        (root / path).unlink(missing_ok=True)


def get_or_create(key: str, build: Callable[[], T], kind: type[T]) -> T:
    found = load(key, kind)
    if found is not None:
        return found
    obj = build()
    save(key, obj)
    return obj


class DatabaseArtifactStore:
    """The ``get_or_create(key, build, kind)`` interface of ``cefsim.store.ArtifactStore``,
    backed by the artifacts table, so ``cefsim.campaign.prepare_*`` reuse across workers."""

    def get_or_create(self, key: str, build: Callable[[], T], kind: type[T]) -> T:
        return get_or_create(key, build, kind)
