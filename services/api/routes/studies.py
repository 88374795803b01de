"""Studies (SPEC §14): submit, list, inspect, cancel, and the study report files.

The report files are built on their first request once every campaign succeeded (from
the campaigns' stored report.json, by ``cefsim.analysis.study_report``) and kept on the
study row, so the worker pipeline is untouched and later requests are a row read.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Query, Response
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy import select
from sqlalchemy.orm import Session

from cefsim.reachability import check_spec
from cefsim.errors import ParameterError
from cefsim.study import StudySpec, admit_study, expand_study

from ...auth.models import ApiKey
from ...campaigns import service as campaigns
from ...campaigns.models import Status
from ...studies import service as studies
from ...studies.models import Study
from ...studies.schemas import StudyCampaignRead, StudyPage, StudyRead, StudySummary
from ...worker.app import enqueue_start
from ..deps import CallerDep, SessionDep, SettingsDep, owner_filter
from ..errors import ApiError
from ..responses import CAMPAIGN_ERRORS as ERRORS
from ..responses import errors
from .robots import require_usable

router = APIRouter(prefix="/studies", tags=["studies"])

StudyId = Annotated[str, Path(description="study id (32 hex digits)", max_length=64)]
MAX_PAGE = 200
MAX_OFFSET = 2**31 - 1


def _study(study_id: str, db_session: Session, caller: ApiKey | None) -> Study:
    study = studies.get(db_session=db_session, study_id=study_id, owner_id=owner_filter(caller))
    if study is None:
        raise ApiError(404, "study_id", f"no study {study_id}", "ids from GET /v1/studies")
    return study


def to_read(study: Study, db_session: Session) -> StudyRead:
    rows = studies.members(db_session=db_session, study=study)
    status, error = studies.status_of(study, rows)
    return StudyRead(
        id=study.id, name=study.name, status=status, error=error,
        progress=studies.progress(db_session=db_session, rows=rows), spec=study.spec, estimate=study.estimate,
        campaigns=[StudyCampaignRead(position=link.position, axis_values=link.axis_values, campaign_id=c.id,
                                     status=c.status, phase=c.phase, reused=link.reused) for link, c in rows],
        files=list(studies.REPORT_FILES) if status == Status.succeeded.value else [],
        created_at=study.created_at, finished_at=studies.finished_at(study, rows, status),
    )


def _summary(study: Study, db_session: Session) -> StudySummary:
    rows = studies.members(db_session=db_session, study=study)
    return StudySummary(id=study.id, name=study.name, status=studies.status_of(study, rows)[0],
                        progress=studies.progress(db_session=db_session, rows=rows), created_at=study.created_at)


def _active_studies(db_session: Session, owner_id) -> int:
    rows, _ = studies.page(db_session=db_session, limit=MAX_PAGE, offset=0, owner_id=owner_id)
    active = 0
    for study in rows:
        status, _ = studies.status_of(study, studies.members(db_session=db_session, study=study))
        active += status in (Status.queued.value, Status.running.value)
    return active


# What the body may hold (cefsim.study.StudySpec checks it; the campaign paths inside
# ``base`` and ``axes`` are checked there too, naming the path).
STUDY_BODY_SCHEMA = StudySpec.model_json_schema()


@router.post("", status_code=202, response_model=StudyRead, responses={**ERRORS, **errors(429, 503)})
def submit(db_session: SessionDep, caller: CallerDep, settings: SettingsDep, response: Response,
           body: Annotated[dict[str, Any], Body(description="a study spec (SPEC §14)", openapi_examples=None,
                                                json_schema_extra=STUDY_BODY_SCHEMA)]) -> StudyRead:
    """Expand the study, check every campaign (SPEC §10, reachable densities), estimate
    the whole study and admit or refuse it (422 naming the dominant factor) before
    anything is stored; then link existing campaigns with the same spec (same key) and
    queue the rest. At most CEF_MAX_ACTIVE_CAMPAIGNS queued + running studies per key
    (a study's campaigns do not count against the campaign limit)."""
    plan = expand_study(body)
    facts = {}
    for c in plan.unique:
        if c.spec.robot not in facts:  # an upload's stored facts: nothing computed here
            facts[c.spec.robot] = require_usable(db_session=db_session, robot=c.spec.robot, caller=caller)
        try:
            check_spec(c.spec, facts[c.spec.robot])
        except ParameterError as err:
            where = ", ".join(f"{p}={v}" for p, v in c.axis_values.items())
            raise ParameterError(err.field, f"campaign at {where}: {err.message}", err.allowed) from None
    estimate = admit_study(plan, settings.budgets())
    owner_id = None if caller is None else caller.id
    if caller is not None:
        # Serialize this key's submissions, as campaigns do.
        db_session.scalar(select(ApiKey.id).where(ApiKey.id == caller.id).with_for_update())
    active = _active_studies(db_session, owner_filter(caller) if caller is not None else campaigns.ANY)
    if active >= settings.max_active_campaigns:
        db_session.rollback()
        raise ApiError(429, "studies", f"{active} studies of this key are queued or running",
                       f"at most {settings.max_active_campaigns} (CEF_MAX_ACTIVE_CAMPAIGNS); wait or cancel one",
                       headers={"Retry-After": "30"})
    study, new_ids = studies.create(db_session=db_session, plan=plan, estimate=estimate, owner_id=owner_id)
    db_session.commit()
    try:
        for campaign_id in new_ids:
            enqueue_start(campaign_id)
    except BrokerError as exc:
        campaigns.fail(db_session=db_session, campaign_ids=new_ids, message="broker unreachable")
        db_session.commit()
        raise ApiError(503, "broker", "the broker is unreachable; the study's campaigns were not queued", None) from exc
    db_session.refresh(study)
    response.headers["Location"] = f"/v1/studies/{study.id}"
    return to_read(study, db_session)


@router.get("", response_model=StudyPage, responses=ERRORS)
def list_studies(
    db_session: SessionDep,
    caller: CallerDep,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> StudyPage:
    """Studies, newest first."""
    rows, total = studies.page(db_session=db_session, limit=limit, offset=offset, owner_id=owner_filter(caller))
    return StudyPage(items=[_summary(s, db_session) for s in rows], total=total, limit=limit, offset=offset)


@router.get("/{study_id}", response_model=StudyRead, responses=ERRORS)
def status(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> StudyRead:
    """Status, progress over all campaigns, and each point's axis values and campaign."""
    return to_read(_study(study_id, db_session, caller), db_session)


@router.post("/{study_id}/cancel", response_model=StudyRead, responses=ERRORS)
def cancel(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> StudyRead:
    """Cancel the study and its queued or running campaigns (a campaign another active
    study also uses goes on for it); cancelling a cancelled study is a no-op."""
    study = _study(study_id, db_session, caller)
    state, _ = studies.status_of(study, studies.members(db_session=db_session, study=study))
    if state in (Status.succeeded.value, Status.failed.value):
        raise ApiError(409, "study_id", f"study already {state}", "queued or running studies")
    studies.cancel(db_session=db_session, study=study)
    db_session.commit()
    db_session.refresh(study)
    return to_read(study, db_session)


def _report(study_id: str, name: str, db_session: Session, caller: ApiKey | None) -> Response:
    study = _study(study_id, db_session, caller)
    state, _ = studies.status_of(study, studies.members(db_session=db_session, study=study))
    if state != Status.succeeded.value:
        raise ApiError(409, "study_id", f"study is {state}, its report exists once every campaign succeeded", "succeeded")
    data = studies.report_file(db_session=db_session, study=study, name=name)
    db_session.commit()
    return Response(data, media_type=studies.MEDIA_TYPES[name])


_FILE = {200: {"description": "the file", "content": {"application/json": {}, "text/html": {}, "text/csv": {}}}}


@router.get("/{study_id}/report.json", response_model=None, responses={**ERRORS, **_FILE})
def report_json(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> Response:
    """The study's report.json (SPEC §14): the same bytes as ``cefsim study``."""
    return _report(study_id, "report.json", db_session, caller)


@router.get("/{study_id}/report.html", response_model=None, responses={**ERRORS, **_FILE})
def report_html(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> Response:
    """The study's report for people: the paper comparison and the figures of the whole matrix."""
    return _report(study_id, "report.html", db_session, caller)


@router.get("/{study_id}/table.csv", response_model=None, responses={**ERRORS, **_FILE})
def table_csv(study_id: StudyId, db_session: SessionDep, caller: CallerDep) -> Response:
    """One row per campaign × density: axis values, P(SDC-C), FIT, SIL, FI runs, speedup, error vs exhaustive."""
    return _report(study_id, "table.csv", db_session, caller)
