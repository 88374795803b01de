"""Dependencies as ``Annotated`` aliases."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from ..auth import service as keys
from ..auth.models import ApiKey
from ..campaigns import service as campaigns
from ..campaigns.models import Campaign, Status
from ..config import Settings, get_settings
from ..database import new_session
from .errors import ApiError


def _session() -> Iterator[Session]:
    session = new_session()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
CampaignId = Annotated[str, Path(description="campaign id (32 hex digits)", max_length=64)]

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


def owner_filter(caller: ApiKey | None):
    """What a caller may see: its own campaigns, or everything while auth is off."""
    return campaigns.ANY if caller is None else caller.id


def _campaign(campaign_id: CampaignId, db_session: SessionDep, caller: CallerDep) -> Campaign:
    campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id, owner_id=owner_filter(caller))
    if campaign is None:
        # Another owner's campaign is indistinguishable from one that does not exist.
        raise ApiError(404, "campaign_id", f"no campaign {campaign_id}", "ids from GET /v1/campaigns")
    return campaign


def _finished(campaign: Annotated[Campaign, Depends(_campaign)]) -> Campaign:
    if campaign.status != Status.succeeded.value:
        raise ApiError(409, "campaign_id", f"campaign is {campaign.status}, reports exist once it succeeded", "succeeded")
    return campaign


CampaignDep = Annotated[Campaign, Depends(_campaign)]
FinishedCampaignDep = Annotated[Campaign, Depends(_finished)]
