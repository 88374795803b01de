"""Dependencies as ``Annotated`` aliases."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path
from sqlalchemy.orm import Session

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


def _campaign(campaign_id: CampaignId, db_session: SessionDep) -> Campaign:
    campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id)
    if campaign is None:
        raise ApiError(404, "campaign_id", f"no campaign {campaign_id}", "ids from GET /v1/campaigns")
    return campaign


def _finished(campaign: Annotated[Campaign, Depends(_campaign)]) -> Campaign:
    if campaign.status != Status.succeeded.value:
        raise ApiError(409, "campaign_id", f"campaign is {campaign.status}, reports exist once it succeeded", "succeeded")
    return campaign


CampaignDep = Annotated[Campaign, Depends(_campaign)]
FinishedCampaignDep = Annotated[Campaign, Depends(_finished)]
