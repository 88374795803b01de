"""Uploading and listing robots (SPEC §16)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from ...robots import service as robots
from ..deps import CallerDep, RobotDep, RobotId, SessionDep, owner_filter
from ..errors import ApiError
from ..responses import errors

router = APIRouter(prefix="/robots", tags=["robots"])

# The largest upload (SPEC §16: 20 MiB compressed) plus room for the multipart framing.
MAX_UPLOAD_BYTES = 20 * (1 << 20)
MAX_REQUEST_BYTES = MAX_UPLOAD_BYTES + 64 * 1024


def _builtin(name: str) -> dict:
    from cefsim.robots import load_robot, robot_summary

    return {**robot_summary(load_robot(name)), "builtin": True}


def _uploaded(row) -> dict:
    return {**row.summary, "builtin": False, "filename": row.filename, "created_at": row.created_at.isoformat()}


@router.post("", status_code=201, responses=errors(401, 413, 422, 500, 503))
def upload(db_session: SessionDep, caller: CallerDep, file: Annotated[UploadFile, File(description="a .urdf, or a .zip with the URDF and its meshes")],
                 end_link: Annotated[str | None, Form(max_length=255)] = None) -> dict:
    """Check and store a robot; 201 with id, dof, joints, links, reach_m. Any problem is a
    422 naming it, and nothing is stored."""
    data = file.file.read(MAX_UPLOAD_BYTES + 1)  # a sync route: the check runs in the thread pool
    if len(data) > MAX_UPLOAD_BYTES:
        raise ApiError(422, "file", f"upload larger than {MAX_UPLOAD_BYTES} bytes", "at most 20 MiB compressed")
    owner_id = None if caller is None else caller.id
    from ...robots.sandbox import Busy

    try:
        row = robots.create(db_session=db_session, filename=file.filename or "robot", data=data,
                            end_link=end_link or None, owner_id=owner_id)
    except Busy as exc:
        raise ApiError(503, "file", str(exc), "retry later", headers={"Retry-After": "10"}) from None
    db_session.commit()
    return _uploaded(row)


@router.get("", responses=errors(401, 500))
def list_robots(db_session: SessionDep, caller: CallerDep) -> dict:
    """The built-in robots and the caller's own uploads."""
    from cefsim.robots import ROBOTS

    own = robots.list_robots(db_session=db_session, owner_id=owner_filter(caller))
    return {"items": [_builtin(name) for name in ROBOTS] + [_uploaded(row) for row in own]}


@router.get("/{robot_id}", responses=errors(401, 404, 422, 500))
def get_robot(robot_id: RobotId, robot: RobotDep) -> dict:
    """One robot's summary; another key's upload is 404."""
    return _builtin(robot_id) if robot is None else _uploaded(robot)
