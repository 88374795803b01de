"""Admission: the one path every submission takes, a campaign or a study's campaigns
(SPEC §13, docs/threat-model.md).

1. ``check(spec)`` per campaign, before any database write: the spec parsed (SPEC §10,
   422), its robot resolved through the caller's tenancy (404), its densities reachable
   (422), its cost estimated with the deployment's shards.
2. ``within_budget(est)``: the per-campaign budgets (CEF_MAX_CPU_SECONDS,
   CEF_MAX_STORED_BYTES, CEF_MEMORY_BUDGET; 422 naming the dominant factor). A dry run
   stops before this and reports the verdict instead.
3. ``admit(new)`` under the owner's submit lock, held until the caller commits (a
   transaction-scoped advisory lock on PostgreSQL, ``BEGIN IMMEDIATE`` on SQLite), so the
   counts below cannot be read by two submissions at once:
   - submissions of the key in the last 60 s (CEF_MAX_SUBMISSIONS_PER_MINUTE) → 429;
   - queued + running campaigns of the key plus the new ones (CEF_MAX_ACTIVE_CAMPAIGNS)
     → 429, or 422 when the new ones alone are more than the limit;
   - stored bytes of the key plus the predicted stored bytes of its queued + running
     campaigns and of the new ones (CEF_MAX_STORED_BYTES_PER_KEY) → 403;
   - predicted CPU seconds of the key's active campaigns plus the new ones
     (CEF_MAX_CPU_SECONDS_PER_KEY) → 403.
   A refusal rolls the session back.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import timedelta

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from cefsim import cost
from cefsim.errors import ParameterError
from cefsim.reachability import check_spec
from cefsim.spec import CampaignSpec

from ..auth.models import ApiKey
from ..campaigns import service as campaigns
from ..campaigns.models import ACTIVE, Campaign
from ..database import utcnow
from .errors import ApiError
from .tenancy import require_robot

WINDOW_SECONDS = 60


def estimate(spec: CampaignSpec, settings) -> cost.CostEstimate:
    """The spec's cost estimate (peak per process with the deployment's shards)."""
    return cost.estimate(spec, shard_motions=settings.shard_motions, max_shards=settings.max_shards)


def _located(err: ParameterError, where: str) -> ParameterError:
    return err if not where else ParameterError(err.field, f"campaign at {where}: {err.message}", err.allowed)


def check(spec: CampaignSpec, *, db_session: Session, caller: ApiKey | None, settings, where: str = "",
          robot_field: str = "robot") -> cost.CostEstimate:
    """Steps 1 of the module docstring for one campaign: 404 for a robot the caller does
    not own, 422 for an unreachable density; returns the estimate."""
    facts = require_robot(spec.robot, db_session=db_session, caller=caller, field=robot_field)
    try:
        check_spec(spec, facts)
    except ParameterError as err:
        raise _located(err, where) from None
    return estimate(spec, settings)


def verdict(est: cost.CostEstimate, settings) -> dict:
    return cost.verdict(est, settings.budgets())


def within_budget(est: cost.CostEstimate, settings, where: str = "") -> None:
    try:
        cost.admit(est, settings.budgets())
    except ParameterError as err:
        raise _located(err, where) from None


def _own(model, owner_id):
    """The rows of ``model`` (Campaign, Study) owned by ``owner_id`` (None: no key)."""
    return model.owner_id.is_(None) if owner_id is None else model.owner_id == owner_id


def _submissions_since(db_session: Session, owner_id, since) -> int:
    """Campaigns submitted on their own plus studies submitted, by the owner, since ``since``."""
    from ..studies.models import Study, StudyCampaign

    of_studies = select(StudyCampaign.campaign_id).where(StudyCampaign.reused.is_(False))
    alone = db_session.scalar(select(func.count()).select_from(Campaign).where(
        _own(Campaign, owner_id), Campaign.created_at >= since, Campaign.id.not_in(of_studies)))
    studies = db_session.scalar(select(func.count()).select_from(Study).where(
        _own(Study, owner_id), Study.created_at >= since))
    return int(alone or 0) + int(studies or 0)


def _in_flight(db_session: Session, owner_id, settings) -> list[cost.CostEstimate]:
    """Estimates of the owner's queued + running campaigns (their stored specs estimated
    again: the cost model is arithmetic, and they are at most CEF_MAX_ACTIVE_CAMPAIGNS)."""
    specs = db_session.scalars(select(Campaign.spec).where(
        _own(Campaign, owner_id), Campaign.status.in_(ACTIVE))).all()
    return [estimate(CampaignSpec.model_validate(spec), settings) for spec in specs]


def lock(*, db_session: Session, owner_id: int | None) -> None:
    """Take the owner's submit lock (until the transaction ends)."""
    campaigns.lock_submissions(db_session=db_session, owner_id=owner_id)


def admit(*, db_session: Session, owner_id: int | None, settings, new: Sequence[cost.CostEstimate],
          what: str = "campaign", locked: bool = False) -> None:
    """Step 3 of the module docstring for one submission adding the campaigns ``new``
    (their estimates; empty for a study that reuses every campaign). Takes the owner's
    submit lock unless ``locked``; on a refusal rolls the session back and raises."""
    try:
        if not locked:
            lock(db_session=db_session, owner_id=owner_id)
        _admit(db_session, owner_id, settings, new, what)
    except BaseException:
        db_session.rollback()
        raise


def _admit(db_session: Session, owner_id, settings, new: Sequence[cost.CostEstimate], what: str) -> None:
    rate = settings.max_submissions_per_minute
    if rate:
        recent = _submissions_since(db_session, owner_id, utcnow() - timedelta(seconds=WINDOW_SECONDS))
        if recent >= rate:
            raise ApiError(429, "submissions", f"{recent} submissions of this key in the last {WINDOW_SECONDS} s",
                           f"at most {rate} per {WINDOW_SECONDS} s (CEF_MAX_SUBMISSIONS_PER_MINUTE); retry later",
                           headers={"Retry-After": str(WINDOW_SECONDS)})
    limit = settings.max_active_campaigns
    if len(new) > limit:
        raise ParameterError("campaigns", f"the {what} adds {len(new)} campaigns; a key may have at most {limit} "
                                          "queued or running", f"at most {limit} new campaigns per submission "
                                                               "(CEF_MAX_ACTIVE_CAMPAIGNS); split the study")
    active = campaigns.count_active(db_session=db_session, owner_id=owner_id)
    if new and active + len(new) > limit:
        adds = "" if len(new) == 1 else f" and the {what} adds {len(new)}"
        raise ApiError(429, "campaigns", f"{active} campaigns of this key are queued or running{adds}",
                       f"at most {limit} (CEF_MAX_ACTIVE_CAMPAIGNS); wait or cancel one",
                       headers={"Retry-After": "30"})
    quota, cpu_quota = settings.max_stored_bytes_per_key, settings.max_cpu_seconds_per_key
    in_flight = _in_flight(db_session, owner_id, settings) if (quota or cpu_quota) and new else []
    if quota:
        stored = campaigns.stored_bytes(db_session=db_session, owner_id=owner_id)
        reserved = sum(int(e.stored_bytes) for e in in_flight)
        predicted = sum(int(e.stored_bytes) for e in new)
        if stored >= quota or stored + reserved + predicted > quota:
            more = (f", its queued and running campaigns are predicted to add {reserved:,} and the {what} "
                    f"{predicted:,}") if new else ""
            raise ApiError(403, "stored_bytes", f"the campaigns of this key store {stored:,} bytes{more}: "
                                                f"over its quota of {quota:,}",
                           f"under {quota:,} bytes (CEF_MAX_STORED_BYTES_PER_KEY); delete finished campaigns "
                           "(DELETE /v1/campaigns/{id}, cef delete ID)")
    if cpu_quota and new:
        running = sum(float(e.cpu_seconds) for e in in_flight)
        predicted_cpu = sum(float(e.cpu_seconds) for e in new)
        if running + predicted_cpu > cpu_quota:
            raise ApiError(403, "cpu_seconds_per_key",
                           f"the queued and running campaigns of this key are predicted to take {running:,.0f} CPU "
                           f"seconds and the {what} {predicted_cpu:,.0f} more, over its quota of {cpu_quota:,.0f}",
                           f"at most {cpu_quota:,.0f} predicted CPU seconds in flight (CEF_MAX_CPU_SECONDS_PER_KEY); "
                           "wait or cancel one")
