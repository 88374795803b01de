"""The service's executor of the campaign graph (:mod:`cefsim.steps`), free of Celery:
one handler per declared step kind reads ids from the database, claims its row, does
its cefsim work, writes its result idempotently and returns the messages to send next
(``(kind, id)`` pairs, each a transition the graph declares). :func:`run` is the one
entry point ``tasks.py`` calls; :func:`reconcile` is the one recovery routine, serving
redelivered messages, worker start and stalled campaigns alike.

Every step may run twice (a redelivered message after a worker died, or a duplicate):
shard results are written with ``UPDATE ... WHERE status != 'done'``, phases move
forward with conditional UPDATEs so exactly one caller wins, and artifacts are keyed
by content so a second write is a no-op.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from datetime import datetime, timedelta, timezone

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError

from cefsim import campaign as cc
from cefsim import steps as graph
from cefsim.content import content_is_bytes, content_sha256
from cefsim.errors import CefsimError
from cefsim.spec import CampaignSpec, parse_spec

from ..artifacts import service as artifacts
from ..artifacts.keys import (
    image_key,
    mcu_counts_key,
    mcu_phase1_key,
    mcu_plan_key,
    motion_set_key,
    phase1_key,
    plan_key,
    roadmap_key,
)
from ..campaigns import files as bundle_files
from ..campaigns import results
from ..campaigns import service as campaigns
from ..campaigns.models import ACTIVE, Campaign, CampaignFile, Phase, Shard, ShardStatus, Status
from ..config import get_settings, private_open
from ..database import session_scope, utcnow
from . import lease

STORE = artifacts.DatabaseArtifactStore()


@dataclass
class Next:
    """Messages a step asks to send: ``(kind, id)``, ``kind`` a step of :mod:`cefsim.steps`
    (its ``unit`` says whether ``id`` is a campaign id or a row id)."""

    messages: list[tuple[str, int | str]] = field(default_factory=list)

    @classmethod
    def of(cls, kind: str, ids) -> "Next":
        return cls([(kind, ident) for ident in ids])

    def __add__(self, other: "Next") -> "Next":
        return Next(self.messages + other.messages)

    def ids(self, kind: str) -> list:
        return [ident for k, ident in self.messages if k == kind]


def _load(key: str, kind):
    obj = artifacts.load(key, kind)
    if obj is None:
        raise RuntimeError(f"artifact {key} is missing")
    return obj


def _inputs(spec: CampaignSpec):
    """Motion set and image of a spec (built by ``start``)."""
    ms_key = motion_set_key(spec)
    return _load(ms_key, cc.MotionSet), _load(image_key(spec, ms_key), cc.Image)


def _ensure_rows(rows: list[Shard]) -> bool:
    """Insert, in one transaction, the rows of every scope among ``rows`` that has none yet
    (a campaign in flight across an upgrade may have some scopes and not others); True if
    this call inserted some."""
    scopes = {row.scope for row in rows}
    try:
        with session_scope() as db_session:
            have = set(db_session.scalars(select(Shard.scope).where(Shard.scope.in_(scopes)).distinct()))
            new = [row for row in rows if row.scope not in have]
            db_session.add_all(new)
        return bool(new)
    except IntegrityError:
        return False  # a concurrent step created them


def _retry_failed(scope: str) -> None:
    """A new campaign asks again for shared rows that failed an earlier one: fresh attempts
    (the rows' claims and the executor's attempts of their steps, ``lease.attempt``)."""
    from sqlalchemy import delete

    from .models import StepAttempt

    with session_scope() as db_session:
        failed = [str(i) for i in db_session.scalars(select(Shard.id).where(
            Shard.scope == scope, Shard.status == ShardStatus.failed.value))]
        if not failed:
            return
        db_session.execute(update(Shard).where(Shard.scope == scope, Shard.status == ShardStatus.failed.value)
                           .values(status=ShardStatus.queued.value, attempts=0, heartbeat_at=None))
        row_kinds = [kind for kind, step in graph.STEP.items() if step.unit == "row"]
        for chunk in range(0, len(failed), 500):
            db_session.execute(delete(StepAttempt).where(StepAttempt.kind.in_(row_kinds),
                                                         StepAttempt.ident.in_(failed[chunk:chunk + 500])))


def _motion_rows(scope: str, kind: str, campaign_id: str, n_motions: int, density: str | None = None,
                 first_index: int = 0) -> list[Shard]:
    """Shard rows over motion ranges (indices from ``first_index``)."""
    ranges = cc.motion_shards(n_motions, get_settings().shard_count(n_motions))
    return [Shard(scope=scope, index=first_index + i, kind=kind, campaign_id=campaign_id, density=density, start=a,
                  stop=b) for i, (a, b) in enumerate(ranges)]


def _pending(scope_filter) -> list[int]:
    with session_scope() as db_session:
        return list(
            db_session.scalars(
                select(Shard.id).where(scope_filter, Shard.status != ShardStatus.done.value).order_by(Shard.index)
            )
        )


def start(campaign_id: str) -> Next:
    """Motion set (swept by motion range on the workers unless stored) and image, then
    Phase 1 shards or a reused Phase 1. Sent again to every waiting campaign when a motion
    set lands; the move to Phase 1 is one conditional UPDATE, so a campaign moves once."""
    with session_scope() as db_session:
        db_session.execute(
            update(Campaign)
            .where(Campaign.id == campaign_id, Campaign.status == Status.queued.value)
            .values(status=Status.running.value, phase=Phase.prepare.value, started_at=utcnow())
        )
        campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id)
        if campaign is None or campaign.status != Status.running.value or campaign.phase != Phase.prepare.value:
            return Next()
        spec = parse_spec(campaign.spec)
        ms_key = motion_set_key(spec)
        # Committed before we look for the motion set: whoever stores it later sees us waiting.
        campaign.motion_set_key = ms_key
    motion_set = artifacts.load(ms_key, cc.MotionSet)
    if motion_set is None:
        return _sweep(campaign_id, spec, ms_key)
    i_key = image_key(spec, ms_key)
    if artifacts.load(i_key, cc.Image) is None:
        _campaign_attempt(campaign_id, "encoding the accelerator image")
        STORE.get_or_create(i_key, lambda: cc.prepare_image(spec, motion_set), cc.Image)
        lease.drop()
    p1_key = phase1_key(spec, ms_key)
    with session_scope() as db_session:
        moved = db_session.execute(
            update(Campaign)
            .where(Campaign.id == campaign_id, Campaign.phase == Phase.prepare.value, Campaign.status == Status.running.value)
            .values(phase1_key=p1_key, phase=Phase.phase1.value)
        ).rowcount == 1
    if not moved:
        return Next()  # a duplicate start moved it on (or it was cancelled)
    # Phase is committed before we look for the result: whoever merges Phase 1 later
    # then sees this campaign waiting (see ``_phase1_landed``).
    scope = campaigns.phase1_scope(p1_key)
    _ensure_rows(_motion_rows(scope, "phase1", campaign_id, motion_set.n_motions))
    _retry_failed(scope)
    with session_scope() as db_session:
        creator = db_session.scalar(select(Shard.campaign_id).where(Shard.scope == scope).limit(1))
        db_session.execute(update(Campaign).where(Campaign.id == campaign_id).values(phase1_reused=creator != campaign_id))
        have_result = artifacts.exists(db_session=db_session, key=p1_key)
    if have_result:
        return _phase1_landed(p1_key)
    return Next.of("phase1_shard", _pending(Shard.scope == scope))


def _sweep(campaign_id: str, spec: CampaignSpec, ms_key: str) -> Next:
    """The motion set is not stored yet: its roadmap (poses and edges), then sweep shards
    over block-aligned motion ranges, shared by every campaign with the same motion set."""
    roadmap = STORE.get_or_create(roadmap_key(ms_key), lambda: cc.prepare_roadmap(spec), cc.Roadmap)
    scope = campaigns.sweep_scope(ms_key)
    ranges = cc.sweep_ranges(roadmap.n_motions, roadmap.grid, get_settings().shard_count(roadmap.n_motions))
    _ensure_rows([Shard(scope=scope, index=i, kind="sweep", campaign_id=campaign_id, start=a, stop=b)
                  for i, (a, b) in enumerate(ranges)])
    _retry_failed(scope)
    pending = _pending(Shard.scope == scope)
    return Next.of("sweep_shard", pending) if pending else _motion_set_landed(ms_key)


def _waiting_for(ms_key: str) -> list[str]:
    """Active campaigns waiting for the motion set ``ms_key``."""
    with session_scope() as db_session:
        return list(db_session.scalars(select(Campaign.id).where(
            Campaign.motion_set_key == ms_key, Campaign.status.in_(ACTIVE), Campaign.phase == Phase.prepare.value)))


def sweep_shard(shard_id: int) -> Next | None:
    with session_scope() as db_session:
        shard = db_session.get(Shard, shard_id)
        if shard is None:
            return Next()
        ms_key = campaigns.get(db_session=db_session, campaign_id=shard.campaign_id).motion_set_key
    if not _waiting_for(ms_key):
        return Next()  # every campaign waiting for this motion set was cancelled or failed
    claimed = _claim(shard_id)
    if claimed is None:
        return None  # done already
    _delay()
    part = cc.sweep_shard(_load(roadmap_key(ms_key), cc.Roadmap), claimed.start, claimed.stop, progress=lease.check_cancelled)
    return _motion_set_landed(ms_key) if _wrote_last(shard_id, campaigns.sweep_scope(ms_key), part) else Next()


def _motion_set_landed(ms_key: str) -> Next:
    """All sweep shards are done: store the motion set once, start the waiting campaigns again."""
    _merge_scope(ms_key, campaigns.sweep_scope(ms_key), lambda blobs: cc.assemble_motion_set(
        _load(roadmap_key(ms_key), cc.Roadmap), [cc.SweptPart.from_bytes(b) for b in blobs]))
    return Next.of("start", _waiting_for(ms_key))


def _wrote_last(shard_id: int, scope: str, part) -> bool:
    """Write a shared shard's part; True if this call wrote it and none of ``scope`` is pending
    (False: a concurrent duplicate wrote it and carries on, or others are still to do)."""
    return _write_shard(shard_id, part.to_bytes()) and not _pending(Shard.scope == scope)


def _merge_scope(key: str, scope: str, merge: Callable[[list[bytes]], object]) -> None:
    """Store artifact ``key`` merged from the results of ``scope``'s shards (in order), once."""
    with session_scope() as db_session:
        if artifacts.exists(db_session=db_session, key=key):
            return
        rows = db_session.execute(select(Shard.result, Shard.result_path).where(Shard.scope == scope)
                                  .order_by(Shard.index)).all()
    artifacts.save(key, merge([bundle_files.shard_result(result, path) for result, path in rows]))


def run(kind: str, ident: int | str, redelivered: bool = False) -> Next:
    """Run one step of kind ``kind`` on ``ident`` (a campaign or row id, by the kind's
    ``unit``). A row found done already means a duplicate — or, when ``redelivered``, an
    earlier delivery that may have died before sending its next messages: then the
    campaigns waiting on the row are reconciled. Raises ``RuntimeError`` on a transition
    the graph does not declare (a bug, caught by the pipeline tests).

    Every message runs inside :class:`lease.attempt`: a step that failed
    ``CEF_MAX_ATTEMPTS`` times (raised, killed by a signal or the kernel, past its time
    limit) raises ``StepFailed`` naming the step and the last failure, and no step runs
    past ``CEF_STEP_TIME_LIMIT``."""
    what = "resume" if kind == graph.RECONCILE else graph.STEP[kind].does
    with lease.attempt(kind, ident, what):  # attempts and the time limit, for every step
        if (seconds := get_settings().step_delay) > 0:
            time.sleep(seconds)  # tests: a window in which the step is in flight
        return _run(kind, ident, redelivered)


def _run(kind: str, ident: int | str, redelivered: bool) -> Next:
    if kind == graph.RECONCILE:
        return reconcile(str(ident))
    nxt = HANDLERS[kind](ident)
    if nxt is None:
        if not redelivered:
            return Next()
        nxt = Next()
        for campaign_id in _dependents(int(ident)):
            nxt += reconcile(campaign_id)
        return nxt
    undeclared = {k for k, _ in nxt.messages} - set(graph.STEP[kind].next)
    if undeclared:
        raise RuntimeError(f"step {kind} sent {sorted(undeclared)}, which cefsim.steps does not declare")
    return nxt


def reconcile(campaign_id: str) -> Next:
    """Send again whatever an active campaign waits for: after a redelivery, at worker
    start (the SQLite broker does not redeliver the message of a worker that died) and
    when it stalls. Compute steps are only sent, never run here; what it may do itself
    is land a finished Phase 1 (building its index reads every part once, if no step did)
    or decide a round from the stored tallies. Duplicates it causes are harmless (rows
    are claimed once, phases move by conditional UPDATEs)."""
    with session_scope() as db_session:
        campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id)
        if campaign is None or campaign.status not in ACTIVE:
            return Next()
        phase, p1_key = Phase(campaign.phase), campaign.phase1_key
    if phase in (Phase.queued, Phase.prepare):
        return Next.of("start", [campaign_id])
    if phase is Phase.phase1:
        pending = _pending(Shard.scope == campaigns.phase1_scope(p1_key))
        return Next.of("phase1_shard", pending) if pending else _phase1_landed(p1_key)
    if phase is Phase.phase2:
        return plan(campaign_id)
    return Next.of("finalize", [campaign_id])


def claim_stalled(stall_seconds: float) -> list[str]:
    """Active campaigns with no progress for ``stall_seconds`` (no change to the campaign
    row nor to any of its shards), each claimed by touching its row with a conditional
    UPDATE, so among several sweeping workers one resumes it, once per stall period.

    Their next message was lost: the broker restarted empty, a send failed, a worker
    died with the SQLite broker. Resuming is idempotent; if the message was only slow,
    the duplicate costs one shard's time."""
    cutoff = utcnow() - timedelta(seconds=stall_seconds)
    claimed = []
    with session_scope() as db_session:
        active = db_session.execute(
            select(Campaign.id, Campaign.motion_set_key, Campaign.phase1_key)
            .where(Campaign.status.in_(ACTIVE), Campaign.updated_at < cutoff)
        ).all()
    for campaign_id, ms_key, p1_key in active:
        with session_scope() as db_session:
            scopes = Shard.campaign_id == campaign_id
            if ms_key:
                scopes = scopes | (Shard.scope == campaigns.sweep_scope(ms_key))
            if p1_key:
                scopes = scopes | (Shard.scope == campaigns.phase1_scope(p1_key))
            last = db_session.scalar(select(func.max(Shard.updated_at)).where(scopes))
            if last is not None and _aware(last) >= cutoff:
                continue
            won = db_session.execute(
                update(Campaign)
                .where(Campaign.id == campaign_id, Campaign.status.in_(ACTIVE), Campaign.updated_at < cutoff)
                .values(updated_at=utcnow())
            ).rowcount == 1
        if won:
            claimed.append(campaign_id)
    return claimed


def _aware(value: datetime) -> datetime:
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value


def running_campaigns() -> list[str]:
    with session_scope() as db_session:
        return list(db_session.scalars(select(Campaign.id).where(Campaign.status == Status.running.value)))


def _write_shard(shard_id: int, result: bytes | None) -> bool:
    """Store a claimed row's result and mark it done (ends its lease); False if a
    concurrent duplicate did first. A result above ``CEF_INLINE_FILE_BYTES`` goes to the
    file store first (a duplicate writes the same bytes under the same name)."""
    stored = {"result": result, "result_path": None, "result_size": None}
    if result is not None and len(result) > get_settings().inline_file_bytes:
        stored = {"result": None, "result_path": bundle_files.store_shard_result(shard_id, result), "result_size": len(result)}
    lease.drop()
    with session_scope() as db_session:
        written = db_session.execute(
            update(Shard)
            .where(Shard.id == shard_id, Shard.status != ShardStatus.done.value)
            .values(status=ShardStatus.done.value, heartbeat_at=None, error=None, **stored)
        )
        return written.rowcount == 1


def _delay() -> None:
    if (seconds := get_settings().shard_delay) > 0:
        time.sleep(seconds)


def _claim(shard_id: int) -> Shard | None:
    """Take a row for this worker (see ``lease``): None if it is already done; raises
    ``StepBusy`` while another live worker runs it and ``StepFailed`` once it was tried
    ``CEF_MAX_ATTEMPTS`` times. Holds the row's lease (heartbeat) until ``_write_shard``."""
    settings = get_settings()
    with session_scope() as db_session:
        shard = db_session.scalars(select(Shard).where(Shard.id == shard_id).with_for_update()).one_or_none()
        if shard is None or shard.status == ShardStatus.done.value:
            return None
        if shard.status == ShardStatus.running.value and lease.heartbeat_fresh(shard.heartbeat_at):
            raise lease.StepBusy(shard_id, shard.worker)
        if shard.attempts >= settings.max_attempts:
            reason = f"; last error: {shard.error}" if shard.error else " (its worker was killed, e.g. for memory)"
            raise lease.StepFailed(f"{lease.describe(shard)} failed {shard.attempts} times{reason}")
        shard.status = ShardStatus.running.value
        shard.attempts += 1
        shard.heartbeat_at, shard.worker = utcnow(), lease.worker_id()
        db_session.flush()
        db_session.expunge(shard)
    lease.hold(lease.Lease(lambda: _wanted(shard), shard_id=shard_id))
    return shard


def _campaign_attempt(campaign_id: str, step: str) -> None:
    """Count a start of a campaign-level step's heavy work and hold a campaign lease
    (heartbeat on the campaign row) until the step ends; ``StepFailed`` once it was
    started ``CEF_MAX_ATTEMPTS`` times in this phase (``advance`` resets the count)."""
    with session_scope() as db_session:
        campaign = db_session.scalars(select(Campaign).where(Campaign.id == campaign_id).with_for_update()).one()
        if campaign.attempts >= get_settings().max_attempts:
            raise lease.StepFailed(f"{step} failed {campaign.attempts} times (its worker raised or was killed, e.g. for memory)")
        campaign.attempts += 1

    def wanted() -> bool:
        with session_scope() as db_session:
            return db_session.scalar(select(Campaign.status).where(Campaign.id == campaign_id)) in ACTIVE

    lease.hold(lease.Lease(wanted, campaign_id=campaign_id))


def _wanted(shard: Shard) -> bool:
    """Some active campaign still waits for the row."""
    return bool(_dependents(shard.id))


def _dependents(row_id: int) -> list[str]:
    """Active campaigns that wait on a row, by its step's ``waits`` (cefsim.steps): every
    campaign waiting for its motion set, every campaign on its Phase 1 key, or its own."""
    with session_scope() as db_session:
        row = db_session.get(Shard, row_id)
        creator = db_session.get(Campaign, row.campaign_id) if row is not None else None
        if creator is None:
            return []
        waits = graph.BY_ROW[row.kind].waits
        if waits == "campaign":
            return [creator.id] if creator.status in ACTIVE else []
        ms_key, p1_key = creator.motion_set_key, creator.phase1_key
    if waits == "motion_set":
        return _waiting_for(ms_key)
    return [c.id for c in _campaigns_on(p1_key)]


def _campaigns_on(p1_key: str, phase: Phase | None = None) -> list[Campaign]:
    with session_scope() as db_session:
        query = select(Campaign).where(Campaign.phase1_key == p1_key, Campaign.status.in_(ACTIVE))
        if phase is not None:
            query = query.where(Campaign.phase == phase.value)
        return list(db_session.scalars(query))


def phase1_shard(shard_id: int) -> Next | None:
    with session_scope() as db_session:
        shard = db_session.get(Shard, shard_id)
        if shard is None:
            return Next()
        creator = campaigns.get(db_session=db_session, campaign_id=shard.campaign_id)
        p1_key = creator.phase1_key
        spec = parse_spec(creator.spec)
    if not _campaigns_on(p1_key):
        return Next()  # every campaign waiting for this Phase 1 was cancelled or failed
    claimed = _claim(shard_id)
    if claimed is None:
        return None  # done already
    _delay()
    motion_set, image = _inputs(spec)
    part = cc.phase1_shard(image, motion_set, claimed.start, claimed.stop, progress=lease.check_cancelled)
    if cc.is_mcu(spec):  # SPEC §15: the event engine on the same range, stored before the row is done
        key = mcu_phase1_key(spec, motion_set_key(spec), claimed.start, claimed.stop)
        if artifacts.load(f"{key}/summary", cc.McuSummary) is None:
            events = cc.mcu_phase1_shard(spec, image, motion_set, claimed.start, claimed.stop,
                                         progress=lease.check_cancelled)
            artifacts.save(key, events, cache=False)  # read back part by part, never cached
            artifacts.save(f"{key}/summary", cc.McuSummary.of(events))
            del events
    results.save_part_summary(p1_key, claimed.index, claimed.start, claimed.stop, part)  # before the row is done
    return _phase1_landed(p1_key) if _wrote_last(shard_id, campaigns.phase1_scope(p1_key), part) else Next()


def _phase1_landed(p1_key: str) -> Next:
    """All Phase 1 shards are done: store its index once (the parts stay in their rows),
    move waiting campaigns on."""
    results.index_phase1(p1_key)
    won = []
    for campaign in _campaigns_on(p1_key, Phase.phase1):
        with session_scope() as db_session:
            if campaigns.advance(db_session=db_session, campaign_id=campaign.id, frm=Phase.phase1, to=Phase.phase2):
                won.append(campaign.id)
    return Next.of("plan", won)


# --- Phase 2 and the report: per density, plan → shards → report section; then one join.
# Densities are independent, so several workers carry them at once. Rows of kind "plan"
# and "phase2" are created together by ``plan``; a density's "report" row is inserted by
# whoever first sees its Phase 2 shards done (the unique (scope, index) lets one win).


def _rows_of(campaign_id: str, kind: str, density: str | None = None):
    condition = (Shard.campaign_id == campaign_id) & (Shard.kind == kind)
    return condition if density is None else condition & (Shard.density == density)


def _running(campaign_id: str, phase: Phase) -> CampaignSpec | None:
    with session_scope() as db_session:
        campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id)
        if campaign is None or campaign.status != Status.running.value or campaign.phase != phase.value:
            return None
        return parse_spec(campaign.spec)


@dataclass
class _DensityRow:
    """A per-density row (plan, Phase 2 shard, report section) being worked on."""

    campaign_id: str
    density: str
    spec: CampaignSpec | None  # None: the campaign is no longer running in Phase 2
    claimed: Shard | None  # None: nothing to do here (done already, or no spec)


def _open(row_id: int) -> _DensityRow | None:
    """Claim a per-density row of a campaign running in Phase 2; None if it is unknown."""
    with session_scope() as db_session:
        row = db_session.get(Shard, row_id)
        if row is None:
            return None
        campaign_id, density = row.campaign_id, row.density
    spec = _running(campaign_id, Phase.phase2)
    claimed = _claim(row_id) if spec is not None else None
    if claimed is not None:
        _delay()
    return _DensityRow(campaign_id, density, spec, claimed)


def plan(campaign_id: str) -> Next:
    """Phase 2 fan-out: a plan row per density and every Phase 2 shard row, created in one
    transaction (so progress totals do not grow), then whatever is ready to run: the
    plans at first; after a lost message (``resume``), the steps the campaign waits for."""
    spec = _running(campaign_id, Phase.phase2)
    if spec is None:
        return Next()
    motion_set = _load(motion_set_key(spec), cc.MotionSet)
    labels = spec.density_labels()
    scope = campaigns.plan_scope(campaign_id)
    rows = [Shard(scope=scope, index=i, kind="plan", campaign_id=campaign_id, density=label, start=0,
                  stop=motion_set.n_motions) for i, label in enumerate(labels)]
    for label in labels:
        rows += _motion_rows(campaigns.phase2_scope(campaign_id, label), "phase2", campaign_id, motion_set.n_motions, label)
    _ensure_rows(rows)
    nxt = Next()
    for label in labels:
        if plans := _pending(_rows_of(campaign_id, "plan", label)):
            nxt += Next.of("plan_density", plans)
        elif shards := _pending(_rows_of(campaign_id, "phase2", label)):
            nxt += Next.of("phase2_shard", shards)
        else:  # its next round, or its report row (sent again if not done)
            nxt += _density_landed(campaign_id, label, resend=True)
    return nxt if nxt.messages else _reports_landed(campaign_id, len(labels))


def plan_density(row_id: int) -> Next | None:
    """Environments and the Phase 2 plan of one density, then that density's shards."""
    if (row := _open(row_id)) is None:
        return Next()
    campaign_id, density, spec = row.campaign_id, row.density, row.spec
    if row.claimed is None:
        return None if spec else Next()
    motion_set, image = _inputs(spec)
    phase1 = results.phase1_parts(phase1_key(spec, motion_set_key(spec)), image)
    envs = cc.prepare_environments(spec, density, STORE)
    STORE.get_or_create(
        plan_key(spec, density), lambda: cc.plan_density(spec, density, phase1, image, envs), cc.Phase2Plan
    )
    if cc.is_mcu(spec):
        STORE.get_or_create(mcu_plan_key(spec, density), lambda: cc.mcu_plan_density(
            spec, density, results.mcu_parts(spec, motion_set_key(spec)), envs), cc.McuPlan)
    if not _write_shard(row_id, None):
        return Next()  # a concurrent duplicate wrote it and carries on
    return Next.of("phase2_shard", _pending(_rows_of(campaign_id, "phase2", density)))


def phase2_shard(shard_id: int) -> Next | None:
    if (row := _open(shard_id)) is None:
        return Next()
    campaign_id, density, spec, claimed = row.campaign_id, row.density, row.spec, row.claimed
    if claimed is None:
        return None if spec else Next()
    motion_set, image = _inputs(spec)
    envs = cc.prepare_environments(spec, density, STORE)
    round_plan = _load(plan_key(spec, density, round=claimed.index // campaigns.ROUND_STRIDE), cc.Phase2Plan)
    phase1 = results.phase1_parts(phase1_key(spec, motion_set_key(spec)), image)
    part = cc.phase2_shard(round_plan, image, motion_set, envs, claimed.start, claimed.stop, phase1)
    if cc.is_mcu(spec) and claimed.index < campaigns.ROUND_STRIDE:  # events: one round, beside round 0
        STORE.get_or_create(mcu_counts_key(spec, density, claimed.start, claimed.stop), lambda: cc.mcu_phase2_shard(
            spec, _load(mcu_plan_key(spec, density), cc.McuPlan), image, motion_set, envs,
            results.mcu_parts(spec, motion_set_key(spec)), claimed.start, claimed.stop), cc.McuCounts)
    # the shard's tally goes beside its counts: the next round is decided from these alone
    tally = cc.shard_tally(round_plan, phase1, part, image, claimed.start, claimed.stop)
    if not _write_shard(shard_id, part.to_bytes(**({} if tally is None else tally.members()))):
        return Next()
    return _density_landed(campaign_id, density, resend=False)


def _density_landed(campaign_id: str, density: str, *, resend: bool) -> Next:
    """A density's Phase 2 shards are all done: its next round (SPEC §6), or, when its
    rounds are over, its report row, sent once by the step that inserted it (or again, if
    not done, when ``resend``: after a redelivery or a lost message)."""
    if _pending(_rows_of(campaign_id, "phase2", density)):
        return Next()
    scope = campaigns.report_scope(campaign_id)
    with session_scope() as db_session:
        index = db_session.scalar(select(Shard.index).where(_rows_of(campaign_id, "plan", density)))
        reported = db_session.scalar(select(Shard.id).where(Shard.scope == scope, Shard.index == index)) is not None
    if not reported:  # the report row exists only once the rounds are over: no need to decide again
        later = _next_round(campaign_id, density)
        if later is not None:
            return later
    created = False
    try:
        with session_scope() as db_session:
            db_session.add(Shard(scope=scope, index=index, kind="report", campaign_id=campaign_id, density=density,
                                 start=0, stop=0))
        created = True
    except IntegrityError:
        pass  # inserted by a concurrent or an earlier step
    with session_scope() as db_session:
        row_id, status = db_session.execute(
            select(Shard.id, Shard.status).where(Shard.scope == scope, Shard.index == index)).one()
    return Next.of("report_density", [row_id] if created or (resend and status != ShardStatus.done.value) else [])


def _next_round(campaign_id: str, density: str) -> Next | None:
    """Every shard of a density's last round is done: decide the next round from the
    integer tallies its shards stored beside their counts (no Phase-1 part is read; a
    round's sites are mapped by its shards), store its plan under the round's content
    key and create its shard rows — once: rows are unique by (scope, index), and a
    duplicate decides the same round (deterministic) and finds them. ``None`` when the
    rounds are over (or the mode has one round); ``Next()`` when the campaign left Phase 2."""
    spec = _running(campaign_id, Phase.phase2)
    if spec is None:
        return Next()
    if spec.mode == "exhaustive":
        return None
    rounds = results.phase2_rounds(campaign_id, density)
    if _pending(_rows_of(campaign_id, "phase2", density)):
        return Next()  # a concurrent last shard of the round created (and sent) the next round first
    motion_set, image = _inputs(spec)
    phase1 = results.phase1_parts(phase1_key(spec, motion_set_key(spec)), image)
    plans = [_load(plan_key(spec, density, round=r), cc.Phase2Plan) for r in range(rounds)]
    totals = results.phase2_totals(campaign_id, density, plans, phase1, image)
    decided = cc.next_density_round(spec, density, plans, phase1, image, totals)
    if decided is None:
        return None
    STORE.get_or_create(plan_key(spec, density, round=rounds), lambda: decided, cc.Phase2Plan)
    scope = campaigns.phase2_scope(campaign_id, density, rounds)
    created = _ensure_rows(_motion_rows(scope, "phase2", campaign_id, motion_set.n_motions, density,
                                        first_index=rounds * campaigns.ROUND_STRIDE))
    # sent by the step that created the rows (a duplicate decided the same round and finds
    # them); rows created but never sent (that step died) are sent again by ``plan`` on resume
    return Next.of("phase2_shard", _pending(Shard.scope == scope) if created else [])


def report_density(row_id: int) -> Next | None:
    """Merge one density's Phase 2 shards, store the counts, build its report section and
    draw its figure; the last density to land sends ``finalize``."""
    if (row := _open(row_id)) is None:
        return Next()
    campaign_id, spec = row.campaign_id, row.spec
    if row.claimed is None:
        return None if spec else Next()
    part = _report_part(spec, campaign_id, row.density)
    if not _write_shard(row_id, json.dumps(part, allow_nan=False).encode()):
        return Next()
    return _reports_landed(campaign_id, len(spec.density_labels()))


def _report_part(spec: CampaignSpec, campaign_id: str, density: str) -> dict:
    """``{"section", "figure"}`` of one density, read part by part from the shard rows."""
    motion_set, image = _inputs(spec)
    phase1 = results.phase1_parts(phase1_key(spec, motion_set_key(spec)), image)
    envs = cc.prepare_environments(spec, density, STORE)
    density_plan = _load(plan_key(spec, density), cc.Phase2Plan)
    counts = results.counts_parts(campaign_id, density, image)
    rounds = results.phase2_rounds(campaign_id, density)
    # the tally from the tallies the shards stored beside their counts (no pass over the parts)
    plans = _RoundPlans(spec, density)
    totals = cc.density_tally(density_plan, lambda: results.phase2_totals(campaign_id, density, plans, phase1, image),
                              phase1, image, rounds)
    # access frequency is measured on the density's environments (density_access), so the
    # motion set's own reads are not needed: not computed, not cached (a word array each)
    section = cc.density_report(spec, image, phase1, density_plan, counts, envs, None, rounds=rounds, totals=totals)
    if cc.is_mcu(spec):
        section = cc.mcu_density_report(spec, image, section, results.mcu_parts(spec, motion_set_key(spec)),
                                        _load(mcu_plan_key(spec, density), cc.McuPlan),
                                        results.mcu_counts_parts(spec, campaign_id, density), envs,
                                        cc.single_bit_models(image, phase1, density_plan, counts, totals))
    return {"section": section, "figure": cc.density_figure(density, section)}


class _RoundPlans:
    """A density's round plans, each loaded when asked for (``plans[r]``)."""

    def __init__(self, spec: CampaignSpec, density: str):
        self.spec, self.density = spec, density

    def __getitem__(self, r: int) -> cc.Phase2Plan:
        return _load(plan_key(self.spec, self.density, round=r), cc.Phase2Plan)


def _reports_landed(campaign_id: str, n_densities: int) -> Next:
    """Every density's report section is done: move to the report phase, once."""
    with session_scope() as db_session:
        done, _ = campaigns.shard_counts(db_session=db_session, scope_filter=_rows_of(campaign_id, "report"))
    if done < n_densities:
        return Next()
    with session_scope() as db_session:
        won = campaigns.advance(db_session=db_session, campaign_id=campaign_id, frm=Phase.phase2, to=Phase.report)
    return Next.of("finalize", [campaign_id] if won else [])


def finalize(campaign_id: str) -> Next:
    """Join the density sections into report.json, build the bundle, store it and finish, once."""
    spec = _running(campaign_id, Phase.report)
    if spec is None:
        return Next()
    _campaign_attempt(campaign_id, "the report")
    motion_set, image = _inputs(spec)
    phase1 = results.phase1_parts(phase1_key(spec, motion_set_key(spec)), image)
    with session_scope() as db_session:
        parts = {density: json.loads(bundle_files.shard_result(result, path)) for density, result, path in db_session.execute(
            select(Shard.density, Shard.result, Shard.result_path).where(
                _rows_of(campaign_id, "report"), Shard.status == ShardStatus.done.value))}
    labels = spec.density_labels()
    for label in set(labels) - set(parts):  # in the report phase since before report sections existed
        parts[label] = _report_part(spec, campaign_id, label)
    finished = cc.CampaignResults(
        spec, motion_set, image, phase1,
        environments={label: cc.prepare_environments(spec, label, STORE) for label in labels},
        plans={label: _load(plan_key(spec, label), cc.Phase2Plan) for label in labels},
        counts={label: results.counts_parts(campaign_id, label, image) for label in labels},
        rounds=None if spec.mode == "exhaustive" else {
            label: results.phase2_rounds(campaign_id, label) for label in labels},
        mcu=results.mcu_results(spec, motion_set_key(spec), campaign_id),
    )
    report = cc.assemble_report(spec, motion_set, image, phase1, {label: parts[label]["section"] for label in labels})
    digests: dict[str, str] = {}
    contents: dict[str, str] = {}  # content_sha256 per file (checksums.json)
    # the exports first: their passes are the step's peak
    exports = [_stored_file(campaign_id, cc.bits_name(spec), lambda f: cc.write_bits(finished, f), digests, contents)]
    if finished.mcu is not None:  # events-<A>.parquet (SPEC §15), as the bits export
        exports.append(_stored_file(campaign_id, cc.events_name(spec), lambda f: cc.write_events(finished, f), digests,
                                    contents))
    writers = cc.bundle_writers(finished, report, {label: parts[label]["figure"] for label in labels}, bits=False)
    rows = [_stored_file(campaign_id, name, write, digests, contents) for name, write in writers.items()] + exports
    checksums = cc.checksums_json({name: {"sha256": digests[name], "content_sha256": contents[name]} for name in digests})
    rows.append(_stored_file(campaign_id, cc.CHECKSUMS, lambda f: f.write(checksums), digests, contents))
    lease.drop()  # before the row lock below, which the heartbeat's UPDATE would wait on
    with session_scope() as db_session:
        # Row lock (a no-op on SQLite, whose writers are serialized anyway): a second
        # finalize waits here, then sees the campaign finished and writes nothing.
        campaign = db_session.scalars(select(Campaign).where(Campaign.id == campaign_id).with_for_update()).one()
        if campaign.status != Status.running.value or campaign.phase != Phase.report.value:
            return Next()
        db_session.add_all(rows)
        campaign.checksum = campaigns.checksum_of_digests(digests)
        campaign.status, campaign.phase, campaign.finished_at = Status.succeeded.value, Phase.done.value, utcnow()
    return Next()


def _stored_file(campaign_id: str, name: str, write: Callable, digests: dict[str, str],
                 contents: dict[str, str]) -> CampaignFile:
    """Bundle file ``name``, streamed by ``write(binary file)`` (``cc.bundle_writers``) to
    the file store (the image of a large campaign is GBs); kept in the row when it is small
    (``CEF_INLINE_FILE_BYTES``). Its byte and content digests go into ``digests`` and
    ``contents``."""
    path = bundle_files.scratch(campaign_id, name)
    try:
        with private_open(path) as f:
            write(f)
        size, digests[name] = path.stat().st_size, bundle_files.sha256_of(path)
        contents[name] = digests[name] if content_is_bytes(name) else content_sha256(name, path)
        row = CampaignFile(campaign_id=campaign_id, name=name, media_type=campaigns.media_type(name), size=size)
        if size <= get_settings().inline_file_bytes:
            row.data = path.read_bytes()
        else:
            row.path = bundle_files.place(campaign_id, name, path)
    finally:
        path.unlink(missing_ok=True)
    return row


def fail(kind: str, ident: int | str, message: str) -> None:
    """A step of ``kind`` failed for good: fail its campaign, or — for a row — mark the row
    failed and fail every campaign waiting on it (a later campaign with the same motion
    set or Phase 1 key re-sends failed shared rows)."""
    if kind == graph.RECONCILE or graph.STEP[kind].unit == "campaign":
        ids = [str(ident)]
    else:
        ids = _dependents(int(ident))
        with session_scope() as db_session:
            db_session.execute(update(Shard).where(Shard.id == int(ident)).values(status=ShardStatus.failed.value))
    with session_scope() as db_session:
        campaigns.fail(db_session=db_session, campaign_ids=ids, message=message)


def placement(campaign_id: str, density: str, heuristic: str, budget: float | int) -> Next:
    """Compute and store a placement map the API was asked for (once per content key)."""
    from ..campaigns import placement as maps

    with session_scope() as db_session:
        campaign = campaigns.get(db_session=db_session, campaign_id=campaign_id)
        if campaign is None or campaign.status != Status.succeeded.value:
            return Next()
        spec, ms_key = parse_spec(campaign.spec), campaign.motion_set_key
    key = maps.key_of(spec, ms_key, density, heuristic, budget)
    if artifacts.load(key, artifacts.Json) is not None:
        return Next()  # a duplicate request, already served
    try:
        maps.store(key, maps.compute(campaign_id, spec, ms_key, density, heuristic, budget))
    except Exception as exc:  # the API answers with why; the worker log has the trace
        maps.store(key, error=exc)
        if not isinstance(exc, CefsimError):
            raise
    return Next()


# One handler per step kind of the graph, checked at import: the declaration and this
# executor cannot drift apart.
HANDLERS: dict[str, Callable[..., Next | None]] = {
    "start": start, "sweep_shard": sweep_shard, "phase1_shard": phase1_shard, "plan": plan,
    "plan_density": plan_density, "phase2_shard": phase2_shard, "report_density": report_density,
    "finalize": finalize,
}
if set(HANDLERS) != set(graph.STEP):
    raise RuntimeError("services.worker.pipeline handles other step kinds than cefsim.steps declares")
