"""Submitting, listing, inspecting and cancelling campaigns."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import JSONResponse
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.orm import Session

from cefsim.spec import CampaignSpec

from ...campaigns import service as campaigns
from ...campaigns.models import ACTIVE, Campaign, Status
from ...campaigns.schemas import CampaignPage, CampaignRead
from ...worker.app import enqueue_start
from ..deps import CallerDep, CampaignDep, SessionDep, SettingsDep, owner_filter
from ..errors import ApiError
from .. import admission, tenancy
from ..responses import CAMPAIGN_ERRORS as ERRORS
from ..responses import errors

router = APIRouter(prefix="/campaigns", tags=["campaigns"])

MAX_PAGE = 200
MAX_OFFSET = 2**31 - 1  # beyond what SQLite and PostgreSQL take as OFFSET


def to_read(campaign: Campaign, db_session: Session) -> CampaignRead:
    files = campaigns.file_names(db_session=db_session, campaign_id=campaign.id) if campaign.status == Status.succeeded.value else []
    return CampaignRead(
        id=campaign.id,
        status=campaign.status,
        phase=campaign.phase,
        progress=campaigns.progress(db_session=db_session, campaign=campaign),
        error=campaign.error,
        spec=campaign.spec,
        created_at=campaign.created_at,
        started_at=campaign.started_at,
        finished_at=campaign.finished_at,
        checksum=campaign.checksum,
        files=files,
    )


DRY_RUN = {200: {"description": "dry_run=true: the cost estimate (SPEC §13) and the admission verdict; nothing stored"}}


@router.post("", status_code=202, response_model=CampaignRead, responses={**ERRORS, **errors(403, 429, 503), **DRY_RUN})
def submit(spec: CampaignSpec, db_session: SessionDep, caller: CallerDep, settings: SettingsDep,
           response: Response,
           dry_run: Annotated[bool, Query(description="estimate and admission verdict only, 200; nothing stored")] = False,
           ) -> CampaignRead:
    """Queue a campaign (SPEC §10 spec; unknown fields, out-of-range values and densities
    the robot's obstacles cannot reach are refused, and so is a campaign whose predicted
    cost exceeds CEF_MAX_CPU_SECONDS, CEF_MAX_STORED_BYTES or CEF_MEMORY_BUDGET, with 422
    naming the factor; a robot that is neither built in nor the key's own upload is 404).
    Per key (services/api/admission.py, the same for studies): at most
    CEF_MAX_SUBMISSIONS_PER_MINUTE submissions a minute and CEF_MAX_ACTIVE_CAMPAIGNS queued
    + running campaigns (429); stored bytes under CEF_MAX_STORED_BYTES_PER_KEY and
    predicted CPU seconds in flight under CEF_MAX_CPU_SECONDS_PER_KEY, this campaign's
    included (403)."""
    est = admission.check(spec, db_session=db_session, caller=caller, settings=settings)
    if dry_run:
        return JSONResponse({"estimate": est.to_dict(), **admission.verdict(est, settings)}, status_code=200)
    admission.within_budget(est, settings)
    owner_id = tenancy.owner_id(caller)
    admission.admit(db_session=db_session, owner_id=owner_id, settings=settings, new=[est])
    campaign = campaigns.create(db_session=db_session, spec=spec, owner_id=owner_id)
    db_session.commit()
    try:
        enqueue_start(campaign.id)
    except BrokerError as exc:
        campaigns.fail(db_session=db_session, campaign_ids=[campaign.id], message="broker unreachable")
        db_session.commit()
        raise ApiError(503, "broker", "the broker is unreachable; the campaign was not queued", None) from exc
    db_session.refresh(campaign)
    response.headers["Location"] = f"/v1/campaigns/{campaign.id}"
    return to_read(campaign, db_session)


@router.get("", response_model=CampaignPage, responses=ERRORS)
def list_campaigns(
    db_session: SessionDep,
    caller: CallerDep,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> CampaignPage:
    """Campaigns, newest first."""
    rows, total = campaigns.page(db_session=db_session, limit=limit, offset=offset, owner_id=owner_filter(caller))
    return CampaignPage(items=[to_read(c, db_session) for c in rows], total=total, limit=limit, offset=offset)


@router.get("/{campaign_id}", response_model=CampaignRead, responses=ERRORS)
def status(campaign: CampaignDep, db_session: SessionDep) -> CampaignRead:
    """Status, phase, progress (shards per phase and a 0..1 fraction) and any error."""
    return to_read(campaign, db_session)


@router.post("/{campaign_id}/cancel", response_model=CampaignRead, responses=ERRORS)
def cancel(campaign: CampaignDep, db_session: SessionDep) -> CampaignRead:
    """Cancel a queued or running campaign; cancelling a cancelled one is a no-op."""
    if not campaigns.cancel(db_session=db_session, campaign_id=campaign.id):
        db_session.refresh(campaign)
        if campaign.status != Status.cancelled.value:
            raise ApiError(409, "campaign_id", f"campaign already {campaign.status}", "queued or running campaigns")
    db_session.commit()
    db_session.refresh(campaign)
    return to_read(campaign, db_session)


@router.delete("/{campaign_id}", status_code=204, response_class=Response, responses=ERRORS)
def delete(campaign: CampaignDep, db_session: SessionDep) -> Response:
    """Delete a succeeded, failed or cancelled campaign with its files, its shards and the
    stored results no other campaign uses (a motion set or Phase 1 that other campaigns
    share stays). 409 for a queued or running campaign: cancel it first."""
    if campaign.status in ACTIVE:
        raise ApiError(409, "campaign_id", f"campaign is {campaign.status}", "succeeded, failed or cancelled "
                                                                             "campaigns (cancel it first)")
    from ...robots import service as robots

    robots.known_contents(db_session=db_session)  # artifact keys name uploads' content hashes
    campaigns.delete(db_session=db_session, campaign=campaign)
    db_session.commit()
    return Response(status_code=204)
