"""Dependencies as ``Annotated`` aliases."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from ..auth import service as keys
from ..auth.models import ApiKey
from ..campaigns.models import Campaign, Status
from ..config import Settings, get_settings
from ..database import new_session
from ..robots.models import UploadedRobot
from ..studies.models import Study
from .errors import ApiError
from .tenancy import owner_filter, resolve  # noqa: F401  (owner_filter: re-exported for the routes)


def _session() -> Iterator[Session]:
    session = new_session()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
CampaignId = Annotated[str, Path(description="campaign id (32 hex digits)", max_length=64)]
StudyId = Annotated[str, Path(description="study id (32 hex digits)", max_length=64)]
RobotId = Annotated[str, Path(description="a built-in name or urdf-<12 hex digits>", max_length=64)]

BEARER = "Bearer"


def _unauthorized(message: str) -> ApiError:
    return ApiError(401, "authorization", message, "Authorization: Bearer <key> (cef-api keys create)",
                    headers={"WWW-Authenticate": BEARER})


_bearer = HTTPBearer(auto_error=False, description="an API key from `cef-api keys create`; required once keys exist")


def _caller(
    request: Request,
    db_session: SessionDep,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
) -> ApiKey | None:
    """The calling key; None while no key was ever issued (the service is open then)."""
    if not keys.any_keys(db_session=db_session):
        return None
    authorization = request.headers.get("authorization")
    if not authorization:
        raise _unauthorized("an API key is required")
    scheme, _, secret = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not secret.strip():
        raise _unauthorized("the Authorization header must be 'Bearer <key>'")
    key = keys.authenticate(db_session=db_session, secret=secret.strip())
    if key is None:
        raise _unauthorized("the API key is unknown or revoked")
    return key


CallerDep = Annotated[ApiKey | None, Depends(_caller)]


def _campaign(campaign_id: CampaignId, db_session: SessionDep, caller: CallerDep) -> Campaign:
    # Another owner's campaign is indistinguishable from one that does not exist.
    return resolve("campaign", campaign_id, db_session=db_session, caller=caller)


def _study(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> Study:
    return resolve("study", study_id, db_session=db_session, caller=caller)


def _robot(robot_id: RobotId, db_session: SessionDep, caller: CallerDep) -> UploadedRobot | None:
    """None for a built-in robot, else the caller's upload."""
    return resolve("robot", robot_id, db_session=db_session, caller=caller)


def _finished(campaign: Annotated[Campaign, Depends(_campaign)]) -> Campaign:
    if campaign.status != Status.succeeded.value:
        raise ApiError(409, "campaign_id", f"campaign is {campaign.status}, reports exist once it succeeded", "succeeded")
    return campaign


CampaignDep = Annotated[Campaign, Depends(_campaign)]
FinishedCampaignDep = Annotated[Campaign, Depends(_finished)]
StudyDep = Annotated[Study, Depends(_study)]
RobotDep = Annotated[UploadedRobot | None, Depends(_robot)]
