"""Bundle files of finished campaigns and large shard results: small ones in their rows
(``files.data``, ``shards.result``), large ones (the bits export: GBs at paper scale; a
paper-scale Phase-1 part: ~140 MB) in the file store, a directory the API and every
worker share (``CEF_FILE_DIR``, default ``<data_dir>/files``; a volume in docker-compose).

A stored bundle file is ``<root>/<campaign id>/<name>``, a shard result
``<root>/shards/<row id>.bin`` (Phase-1 rows pass between campaigns, so not under one);
each is written to a temporary name and renamed, so a reader never sees half a file and
two workers writing the same row write the same bytes. Files are 0600, folders 0700. The row records the relative
path and the size.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from ..config import get_settings, private_folder, private_open
from .models import CampaignFile

CHUNK = 1 << 20


def campaign_dir(campaign_id: str) -> Path:
    return get_settings().files_root / campaign_id


def place(campaign_id: str, name: str, source: Path) -> str:
    """Move the finished file ``source`` into the store; returns its relative path."""
    folder = private_folder(campaign_dir(campaign_id))
    os.chmod(source, 0o600)
    os.replace(source, folder / name)  # atomic on one filesystem (source is made in the store)
    return f"{campaign_id}/{name}"


def scratch(campaign_id: str, name: str) -> Path:
    """A temporary path in the store for a file being written (same filesystem as ``place``)."""
    folder = private_folder(campaign_dir(campaign_id))
    return folder / f".{name}.{os.getpid()}.tmp"


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(CHUNK):
            digest.update(block)
    return digest.hexdigest()


def chunks(stored: CampaignFile) -> Iterator[bytes]:
    """The file's bytes in chunks (bounded memory whatever its size)."""
    if stored.path is None:
        view = memoryview(stored.data)
        for at in range(0, len(view), CHUNK):
            yield bytes(view[at : at + CHUNK])
        return
    with open(get_settings().files_root / stored.path, "rb") as f:
        while block := f.read(CHUNK):
            yield block


def read(stored: CampaignFile) -> bytes:
    """The whole file (for small documents: report.json, report.html)."""
    return stored.data if stored.path is None else b"".join(chunks(stored))


def remove(campaign_id: str) -> None:
    """Delete a campaign's stored files (its rows go with the campaign)."""
    shutil.rmtree(campaign_dir(campaign_id), ignore_errors=True)


SHARDS = "shards"


def store_shard_result(shard_id: int, data: bytes) -> str:
    """Write a shard's result into the store (temporary name, then renamed); returns its
    relative path."""
    folder = private_folder(get_settings().files_root / SHARDS)
    tmp = folder / f".{shard_id}.{os.getpid()}.tmp"
    with private_open(tmp) as f:
        f.write(data)
    os.replace(tmp, folder / f"{shard_id}.bin")
    return f"{SHARDS}/{shard_id}.bin"


def shard_result(result: bytes | None, path: str | None) -> bytes | None:
    """A shard's result bytes, from its row or from the store."""
    if path is None:
        return result
    return (get_settings().files_root / path).read_bytes()


def remove_shard_results(paths) -> None:
    """Delete stored shard results (their rows are gone)."""
    root = get_settings().files_root
    for path in paths:
        (root / path).unlink(missing_ok=True)
