"""Robot uploads: check with cefsim, store per owner, list, fetch, materialize for workers.

Every function takes the session as ``db_session=``; none commits (the caller does).
``owner_id=ANY`` means no owner filter (workers, or the API while auth is off).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from ..campaigns.service import ANY, _Any
from ..config import get_settings, private_folder, private_open
from .models import UploadedRobot

BUILTIN_ALLOWED = "a built-in robot or an id from GET /v1/robots"


def robot_dir() -> Path:
    """Where cefsim finds materialized uploads: ``$CEFSIM_ROBOT_DIR``, by default
    ``<data_dir>/robots`` (set for this process by :func:`install`)."""
    return Path(os.environ.get("CEFSIM_ROBOT_DIR") or get_settings().data_dir.resolve() / "robots")


_installed = False


def install() -> None:
    """Point cefsim at the robot folder and let it fetch unknown ids from the database
    (once per process; the API calls it only where it needs a robot's geometry)."""
    global _installed
    if _installed:
        return
    from ..observability import import_pybullet_quietly

    import_pybullet_quietly()  # its banner would break JSON log lines
    import cefsim.robots as robots

    os.environ.setdefault("CEFSIM_ROBOT_DIR", str(robot_dir()))
    robots.add_robot_resolver(_resolve)
    _installed = True


def _resolve(robot_id: str) -> None:
    from ..database import session_scope

    with session_scope() as db_session:
        materialize(db_session=db_session, robot_id=robot_id)


def _owned(query, owner_id):
    if owner_id is ANY:
        return query
    return query.where(UploadedRobot.owner_id.is_(None) if owner_id is None else UploadedRobot.owner_id == owner_id)


def check(*, filename: str, data: bytes, end_link: str | None) -> dict:
    """The SPEC §16 summary of an upload with its derived facts under ``"facts"``; raises
    ``ParameterError`` on any bad input (before anything is stored). Parsing and checking
    run in a child process with the ``CEF_UPLOAD_*`` limits (:mod:`.sandbox`): this
    process never parses an upload."""
    from .sandbox import check_upload

    settings = get_settings()
    answer = check_upload(filename, data, end_link, memory=settings.upload_memory_bytes,
                          cpu=settings.upload_cpu_seconds, wall=settings.upload_wall_seconds,
                          concurrency=settings.upload_concurrency)
    return {**answer["summary"], "facts": answer["facts"]}


def create(*, db_session: Session, filename: str, data: bytes, end_link: str | None,
           owner_id: int | None) -> UploadedRobot:
    """Check and store an upload for ``owner_id``; the same content again returns the row."""
    summary = check(filename=filename, data=data, end_link=end_link)
    row = get(db_session=db_session, robot_id=summary["id"], owner_id=owner_id)
    if row is None:
        row = UploadedRobot(robot_id=summary["id"], owner_id=owner_id, filename=filename[:255], end_link=end_link,
                            size=len(data), data=data, summary=summary)
        db_session.add(row)
        db_session.flush()
    elif "facts" not in (row.summary or {}):
        row.summary = summary
        db_session.flush()
    return row


def facts(*, db_session: Session, row: UploadedRobot) -> dict:
    """The stored derived facts of an upload (``cefsim.reachability.robot_facts``); a row
    stored before facts existed is checked once more (in the child) and updated."""
    stored = (row.summary or {}).get("facts")
    if stored is None:
        fresh = check(filename=row.filename, data=row.data, end_link=row.end_link)
        row.summary = {**(row.summary or {}), "facts": fresh["facts"]}
        db_session.flush()
        stored = fresh["facts"]
    return stored


def known_contents(*, db_session: Session) -> None:
    """Give cefsim the content hash of every stored upload (from its facts), so artifact
    keys (``cefsim.robots.robot_content_key``) are computed without parsing an upload in
    this process; uploads stored before facts existed are loaded as before (``install``)."""
    import cefsim.robots

    missing = False
    for robot_id, summary in db_session.execute(select(UploadedRobot.robot_id, UploadedRobot.summary)):
        sha = ((summary or {}).get("facts") or {}).get("content_sha256")
        if sha:
            cefsim.robots.known_content(robot_id, sha)
        else:
            missing = True
    if missing:
        install()


def get(*, db_session: Session, robot_id: str, owner_id: int | None | _Any = ANY) -> UploadedRobot | None:
    return db_session.scalar(_owned(select(UploadedRobot).where(UploadedRobot.robot_id == robot_id), owner_id)
                             .order_by(UploadedRobot.pk).limit(1))


def list_robots(*, db_session: Session, owner_id: int | None | _Any = ANY) -> Sequence[UploadedRobot]:
    return db_session.scalars(_owned(select(UploadedRobot), owner_id).order_by(UploadedRobot.created_at,
                                                                                UploadedRobot.pk)).all()


def materialize(*, db_session: Session, robot_id: str) -> bool:
    """Write the stored upload of ``robot_id`` into ``<robot dir>/<id>/`` (``source.zip`` or
    ``source.urdf``, and ``end_link``) for cefsim; False when no such robot is stored."""
    row = get(db_session=db_session, robot_id=robot_id)
    if row is None:
        return False
    folder = private_folder(robot_dir() / robot_id)
    if row.end_link:
        with private_open(folder / "end_link", "w") as f:
            f.write(row.end_link)
    name = "source.zip" if row.data[:4] == b"PK\x03\x04" else "source.urdf"
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".source.")  # 0600
    with os.fdopen(fd, "wb") as f:
        f.write(row.data)
    os.replace(tmp, folder / name)
    return True
