"""Studies (SPEC §14): submit, list, inspect, cancel, and the study report files.

The report files are built on their first request once every campaign succeeded (from
the campaigns' stored report.json, by ``cefsim.study_report``) and kept on the
study row, so the worker pipeline is untouched and later requests are a row read.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query, Response
from kombu.exceptions import OperationalError as BrokerError
from sqlalchemy.orm import Session

from cefsim.study import StudySpec, estimate_study, expand_study

from ...campaigns import service as campaigns
from ...campaigns.models import Status
from ...studies import service as studies
from ...studies.models import Study
from ...studies.schemas import StudyCampaignRead, StudyPage, StudyRead, StudySummary
from ...worker.app import enqueue_start
from .. import admission, tenancy
from ..deps import CallerDep, SessionDep, SettingsDep, StudyDep, owner_filter
from ..errors import ApiError
from ..responses import CAMPAIGN_ERRORS as ERRORS
from ..responses import errors

router = APIRouter(prefix="/studies", tags=["studies"])

MAX_PAGE = 200
MAX_OFFSET = 2**31 - 1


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


# What the body may hold (cefsim.study.StudySpec checks it; the campaign paths inside
# ``base`` and ``axes`` are checked there too, naming the path).
STUDY_BODY_SCHEMA = StudySpec.model_json_schema()


def _where(axis_values: dict) -> str:
    return ", ".join(f"{p}={v}" for p, v in axis_values.items()) or "the base spec"


@router.post("", status_code=202, response_model=StudyRead, responses={**ERRORS, **errors(403, 429, 503)})
def submit(db_session: SessionDep, caller: CallerDep, settings: SettingsDep, response: Response,
           body: Annotated[dict[str, Any], Body(description="a study spec (SPEC §14)", openapi_examples=None,
                                                json_schema_extra=STUDY_BODY_SCHEMA)]) -> StudyRead:
    """Expand the study and admit it as its campaigns would be one by one, before anything
    is stored (services/api/admission.py): every campaign checked (SPEC §10, a robot of
    the key's own or built in — else 404 —, reachable densities) and within the
    per-campaign budgets (422 naming the campaign and the dominant factor); then, for the
    campaigns not linked to an existing one with the same spec (same key), the key's
    submission rate and active-campaign limit (429) and its stored-bytes and CPU-seconds
    quotas (403). Then link the existing campaigns and queue the new ones."""
    plan = expand_study(body)
    estimates: dict[str, object] = {}
    for c in plan.unique:
        where = _where(c.axis_values)
        est = admission.check(c.spec, db_session=db_session, caller=caller, settings=settings, where=where,
                              robot_field="axes.robot" if "robot" in c.axis_values else "base.robot")
        admission.within_budget(est, settings, where)
        estimates[c.campaign_id] = est
    estimate = estimate_study(plan)
    owner_id = tenancy.owner_id(caller)
    admission.lock(db_session=db_session, owner_id=owner_id)
    new = [estimates[c.campaign_id] for c in plan.unique
           if studies.find_reusable(db_session=db_session, digest=c.spec.digest(), owner_id=owner_id) is None]
    admission.admit(db_session=db_session, owner_id=owner_id, settings=settings, new=new, what="study", locked=True)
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
def status(study: StudyDep, db_session: SessionDep) -> StudyRead:
    """Status, progress over all campaigns, and each point's axis values and campaign."""
    return to_read(study, db_session)


@router.post("/{study_id}/cancel", response_model=StudyRead, responses=ERRORS)
def cancel(study: StudyDep, db_session: SessionDep) -> StudyRead:
    """Cancel the study and its queued or running campaigns (a campaign another active
    study also uses goes on for it); cancelling a cancelled study is a no-op."""
    state, _ = studies.status_of(study, studies.members(db_session=db_session, study=study))
    if state in (Status.succeeded.value, Status.failed.value):
        raise ApiError(409, "study_id", f"study already {state}", "queued or running studies")
    studies.cancel(db_session=db_session, study=study)
    db_session.commit()
    db_session.refresh(study)
    return to_read(study, db_session)


def _report(study: Study, name: str, db_session: Session) -> Response:
    state, _ = studies.status_of(study, studies.members(db_session=db_session, study=study))
    if state != Status.succeeded.value:
        raise ApiError(409, "study_id", f"study is {state}, its report exists once every campaign succeeded", "succeeded")
    data = studies.report_file(db_session=db_session, study=study, name=name)
    db_session.commit()
    return Response(data, media_type=studies.MEDIA_TYPES[name])


_FILE = {200: {"description": "the file", "content": {"application/json": {}, "text/html": {}, "text/csv": {}}}}


@router.get("/{study_id}/report.json", response_model=None, responses={**ERRORS, **_FILE})
def report_json(study: StudyDep, db_session: SessionDep) -> Response:
    """The study's report.json (SPEC §14): the same bytes as ``cefsim study``."""
    return _report(study, "report.json", db_session)


@router.get("/{study_id}/report.html", response_model=None, responses={**ERRORS, **_FILE})
def report_html(study: StudyDep, db_session: SessionDep) -> Response:
    """The study's report for people: the paper comparison and the figures of the whole matrix."""
    return _report(study, "report.html", db_session)


@router.get("/{study_id}/table.csv", response_model=None, responses={**ERRORS, **_FILE})
def table_csv(study: StudyDep, db_session: SessionDep) -> Response:
    """One row per campaign × density: axis values, P(SDC-C), FIT, SIL, FI runs, speedup, error vs exhaustive."""
    return _report(study, "table.csv", db_session)
