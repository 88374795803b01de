"""Service functions on studies. Each takes the session as ``db_session=`` and leaves
committing to the caller.

A study's campaigns are ordinary campaign rows: a point of the study whose spec equals
(same owner, same spec digest) a succeeded, queued or running campaign reuses it; any
other gets a new campaign, queued by the caller after commit. Another key's campaigns
are never looked at. The study report is built from the campaigns' stored report.json
by the same code as ``cefsim study`` (``cefsim.study_report``).
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Sequence

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session

from cefsim.study import Study as StudyPlan
from cefsim.study import expand_study

from ..campaigns import files as bundle_files
from ..campaigns import service as campaigns
from ..campaigns.models import ACTIVE, Campaign, Status
from ..database import utcnow
from .models import Study, StudyCampaign

REPORT_FILES = ("report.json", "report.html", "table.csv")
MEDIA_TYPES = {"report.json": "application/json", "report.html": "text/html; charset=utf-8",
               "table.csv": "text/csv; charset=utf-8"}
_COLUMN = {"report.json": "report_json", "report.html": "report_html", "table.csv": "table_csv"}
# Preferred campaign to reuse: a finished one, else the one furthest along.
_REUSE_ORDER = case((Campaign.status == Status.succeeded.value, 0), (Campaign.status == Status.running.value, 1), else_=2)

# SPEC §13 budgets until the settings carry them (issue 13): one 2-core, 24 GiB host.
def _owned(query, model, owner_id):
    if owner_id is campaigns.ANY:
        return query
    return query.where(model.owner_id.is_(None) if owner_id is None else model.owner_id == owner_id)


def find_reusable(*, db_session: Session, digest: str, owner_id: int | None) -> Campaign | None:
    """A succeeded or active campaign of this owner with this spec digest, if any."""
    query = select(Campaign).where(
        Campaign.spec_digest == digest,
        Campaign.status.in_([Status.succeeded.value, *ACTIVE]),
        Campaign.owner_id.is_(None) if owner_id is None else Campaign.owner_id == owner_id,
    ).order_by(_REUSE_ORDER, Campaign.created_at, Campaign.id).limit(1)
    return db_session.scalar(query)


def create(*, db_session: Session, plan: StudyPlan, estimate: dict, owner_id: int | None) -> tuple[Study, list[str]]:
    """Store the study and link its campaigns; returns the study and the ids of the
    campaigns created for it (to queue after commit), in study order."""
    study = Study(id=uuid.uuid4().hex, owner_id=owner_id, name=plan.spec.name, spec=plan.spec.canonical(),
                  spec_digest=plan.spec.digest(), n_campaigns=len(plan.campaigns), cancelled=False,
                  estimate=estimate)
    db_session.add(study)
    by_digest: dict[str, tuple[str, bool]] = {}
    new_ids: list[str] = []
    for c in plan.unique:
        digest = c.spec.digest()
        existing = find_reusable(db_session=db_session, digest=digest, owner_id=owner_id)
        if existing is not None:
            by_digest[digest] = (existing.id, True)
        else:
            row = campaigns.create(db_session=db_session, spec=c.spec, owner_id=owner_id)
            by_digest[digest] = (row.id, False)
            new_ids.append(row.id)
    for position, c in enumerate(plan.campaigns):
        campaign_id, reused = by_digest[c.spec.digest()]
        db_session.add(StudyCampaign(study_id=study.id, position=position, campaign_id=campaign_id,
                                     axis_values=c.axis_values, reused=reused))
    db_session.flush()
    return study, new_ids


def get(*, db_session: Session, study_id: str, owner_id=campaigns.ANY) -> Study | None:
    """The study, or None if it does not exist or belongs to another owner."""
    return db_session.scalar(_owned(select(Study).where(Study.id == study_id), Study, owner_id))


def page(*, db_session: Session, limit: int, offset: int, owner_id=campaigns.ANY) -> tuple[Sequence[Study], int]:
    """Newest first; ``total`` counts every study of the owner."""
    total = db_session.scalar(_owned(select(func.count()).select_from(Study), Study, owner_id))
    rows = db_session.scalars(
        _owned(select(Study), Study, owner_id).order_by(Study.created_at.desc(), Study.id).limit(limit).offset(offset)
    ).all()
    return rows, int(total or 0)


def members(*, db_session: Session, study: Study) -> list[tuple[StudyCampaign, Campaign]]:
    """The study's points in study order, each with its campaign."""
    rows = db_session.execute(
        select(StudyCampaign, Campaign).join(Campaign, Campaign.id == StudyCampaign.campaign_id)
        .where(StudyCampaign.study_id == study.id).order_by(StudyCampaign.position)
    ).all()
    return [(link, campaign) for link, campaign in rows]


def status_of(study: Study, rows: Sequence[tuple[StudyCampaign, Campaign]]) -> tuple[str, str | None]:
    """``(status, error)``: cancelled if the study was; failed if a campaign failed, was
    cancelled or is gone; succeeded once every campaign succeeded; running once any
    started; else queued."""
    if study.cancelled:
        return Status.cancelled.value, None
    if len(rows) < study.n_campaigns:
        return Status.failed.value, f"{study.n_campaigns - len(rows)} of the study's campaigns no longer exist"
    for link, c in rows:
        if c.status in (Status.failed.value, Status.cancelled.value):
            return Status.failed.value, f"campaign {c.id} ({_words(link.axis_values)}) {c.status}" + (
                f": {c.error}" if c.error else "")
    statuses = {c.status for _, c in rows}
    if statuses == {Status.succeeded.value}:
        return Status.succeeded.value, None
    if statuses & {Status.running.value, Status.succeeded.value}:
        return Status.running.value, None
    return Status.queued.value, None


def finished_at(study: Study, rows: Sequence[tuple[StudyCampaign, Campaign]], status: str):
    """When the study ended: its cancellation, else the last of its campaigns to finish."""
    if study.cancelled:
        return study.finished_at
    if status in (Status.succeeded.value, Status.failed.value):
        return max((c.finished_at for _, c in rows if c.finished_at is not None), default=None)
    return None


def _words(values: dict) -> str:
    return ", ".join(f"{k}={v if isinstance(v, str) else json.dumps(v, sort_keys=True)}" for k, v in values.items())


def progress(*, db_session: Session, rows: Sequence[tuple[StudyCampaign, Campaign]]) -> dict:
    """Campaign counts by status and the mean of their progress fractions (each distinct
    campaign once; a finished campaign counts 1)."""
    distinct = {c.id: c for _, c in rows}
    counts = {s.value: 0 for s in Status}
    fractions = []
    for c in distinct.values():
        counts[c.status] += 1
        done = c.status in (Status.succeeded.value, Status.failed.value, Status.cancelled.value)
        fractions.append(1.0 if done else campaigns.progress(db_session=db_session, campaign=c)["fraction"])
    return {"campaigns": len(distinct), **counts,
            "fraction": round(sum(fractions) / len(fractions), 4) if fractions else 1.0}


def cancel(*, db_session: Session, study: Study) -> list[str]:
    """Mark the study cancelled and cancel its active campaigns, except those another
    not-cancelled study also uses (they go on for it). Returns the cancelled ids."""
    study.cancelled = True
    study.finished_at = study.finished_at or utcnow()
    mine = {c.id for _, c in members(db_session=db_session, study=study) if c.status in ACTIVE}
    shared = set(db_session.scalars(
        select(StudyCampaign.campaign_id).join(Study, Study.id == StudyCampaign.study_id)
        .where(StudyCampaign.campaign_id.in_(mine), Study.id != study.id, Study.cancelled.is_(False))
    )) if mine else set()
    done = [cid for cid in sorted(mine - shared) if campaigns.cancel(db_session=db_session, campaign_id=cid)]
    db_session.flush()
    return done


def plan_of(study: Study) -> StudyPlan:
    return expand_study(study.spec)


def report_file(*, db_session: Session, study: Study, name: str) -> bytes:
    """One report file of a succeeded study, built (all three at once) on first request
    from the campaigns' stored report.json and kept on the study row."""
    cached = getattr(study, _COLUMN[name])
    if cached is not None:
        return cached
    from cefsim.study_report import study_bundle

    plan = plan_of(study)
    rows = members(db_session=db_session, study=study)
    reports: dict[str, dict] = {}
    for (link, campaign), point in zip(rows, plan.campaigns):
        if point.campaign_id not in reports:
            stored = campaigns.get_file(db_session=db_session, campaign_id=campaign.id, name="report.json")
            reports[point.campaign_id] = json.loads(bundle_files.read(stored))
    files = study_bundle(plan, reports)
    for file_name, data in files.items():
        setattr(study, _COLUMN[file_name], data)
    db_session.flush()
    return files[name]
