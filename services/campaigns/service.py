"""Service functions on campaigns, shards and files. Each takes the session as
``db_session=`` and leaves committing to the caller, except where a step must be
atomic on its own (the conditional UPDATEs that move a campaign forward)."""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence

from sqlalchemy import and_, case, func, select, text, update
from sqlalchemy import delete as delete_rows
from sqlalchemy.orm import Session

from cefsim.spec import CampaignSpec
from cefsim.versions import versioned

from ..database import utcnow
from .models import ACTIVE, Campaign, CampaignFile, Phase, Shard, ShardStatus, Status

# How much of the whole run each phase stands for in ``progress.fraction``.
_WEIGHTS = {Phase.prepare: 0.05, Phase.phase1: 0.45, Phase.phase2: 0.45, Phase.report: 0.05}
_ORDER = [Phase.queued, Phase.prepare, Phase.phase1, Phase.phase2, Phase.report, Phase.done]

MEDIA_TYPES = {
    ".json": "application/json",
    ".html": "text/html; charset=utf-8",
    ".npz": "application/octet-stream",
    ".parquet": "application/vnd.apache.parquet",
}


def sweep_scope(motion_set_key: str) -> str:
    """Rows of a motion set's swept-space shards (shared by campaigns, like Phase 1)."""
    return f"sweep/{motion_set_key}"


def phase1_scope(phase1_key: str) -> str:
    return f"phase1/{phase1_key}"


# Phase 2 rows of round r have the index r·ROUND_STRIDE + shard (so index order is round
# order across a density's scopes, and a round's rows are told apart without a column).
ROUND_STRIDE = 1_000_000


def phase2_scope(campaign_id: str, density: str, round: int = 0) -> str:
    """Rows of one density's Phase 2 shards of one round (round 0: the scope of before)."""
    base = f"phase2/{campaign_id}/{density}"
    return base if not round else f"{base}/round={int(round)}"


def plan_scope(campaign_id: str) -> str:
    """Rows of the per-density Phase 2 plans (index = the density's position in the spec)."""
    return f"plan/{campaign_id}"


def report_scope(campaign_id: str) -> str:
    """Rows of the per-density report sections (index as in ``plan_scope``)."""
    return f"report/{campaign_id}"


def create(*, db_session: Session, spec: CampaignSpec, owner_id: int | None = None) -> Campaign:
    campaign = Campaign(
        id=uuid.uuid4().hex,
        owner_id=owner_id,
        spec=spec.canonical(),
        spec_digest=spec.digest(),
        status=Status.queued.value,
        phase=Phase.queued.value,
    )
    db_session.add(campaign)
    db_session.flush()
    return campaign


class _Any:
    """``owner_id=ANY``: no owner filter (workers; the API before any key exists)."""

    def __repr__(self) -> str:
        return "ANY"


ANY = _Any()


def _owned(query, owner_id):
    if owner_id is ANY:
        return query
    return query.where(Campaign.owner_id.is_(None) if owner_id is None else Campaign.owner_id == owner_id)


def get(*, db_session: Session, campaign_id: str, owner_id: int | None | _Any = ANY) -> Campaign | None:
    """The campaign, or None if it does not exist or belongs to another owner."""
    return db_session.scalar(_owned(select(Campaign).where(Campaign.id == campaign_id), owner_id))


def page(*, db_session: Session, limit: int, offset: int, owner_id: int | None | _Any = ANY) -> tuple[Sequence[Campaign], int]:
    """Newest first; ``total`` counts every campaign of the owner."""
    total = db_session.scalar(_owned(select(func.count()).select_from(Campaign), owner_id))
    rows = db_session.scalars(
        _owned(select(Campaign), owner_id).order_by(Campaign.created_at.desc(), Campaign.id).limit(limit).offset(offset)
    ).all()
    return rows, int(total or 0)


def count_active(*, db_session: Session, owner_id: int | None | _Any = ANY) -> int:
    """Queued plus running campaigns of one owner, and cancelled ones whose last step is
    still running (a live heartbeat): cancel stops a step at its next boundary, and its
    slot is free only then."""
    from datetime import timedelta

    from ..config import get_settings

    live = utcnow() - timedelta(seconds=3 * get_settings().heartbeat_seconds)
    still_running = (
        select(Shard.id)
        .where(Shard.campaign_id == Campaign.id, Shard.status == ShardStatus.running.value, Shard.heartbeat_at > live)
        .exists()
    )
    busy = Campaign.status.in_(ACTIVE) | ((Campaign.status == Status.cancelled.value) & still_running)
    query = _owned(select(func.count()).select_from(Campaign).where(busy), owner_id)
    return int(db_session.scalar(query) or 0)


def results_checksum(files: dict[str, bytes]) -> str:
    """SHA-256 over the sorted lines ``<name> <sha256 of its bytes>`` of the bundle
    (report.json among them): equal bundles, equal checksums."""
    return checksum_of_digests({name: hashlib.sha256(data).hexdigest() for name, data in files.items()})


def checksum_of_digests(digests: dict[str, str]) -> str:
    """:func:`results_checksum` from each file's SHA-256 (files in the store are hashed
    as they are read, never held whole)."""
    lines = "".join(f"{name} {digests[name]}\n" for name in sorted(digests))
    return hashlib.sha256(lines.encode()).hexdigest()


def cancel(*, db_session: Session, campaign_id: str) -> bool:
    """Mark an active campaign cancelled; its queued shards see it and exit."""
    result = db_session.execute(
        update(Campaign)
        .where(Campaign.id == campaign_id, Campaign.status.in_(ACTIVE))
        .values(status=Status.cancelled.value, finished_at=utcnow())
    )
    return result.rowcount == 1


def advance(*, db_session: Session, campaign_id: str, frm: Phase, to: Phase) -> bool:
    """Move a running campaign from one phase to the next; True for exactly one caller."""
    result = db_session.execute(
        update(Campaign)
        .where(Campaign.id == campaign_id, Campaign.phase == frm.value, Campaign.status == Status.running.value)
        .values(phase=to.value, attempts=0)
    )
    db_session.commit()
    return result.rowcount == 1


def fail(*, db_session: Session, campaign_ids: Sequence[str], message: str) -> None:
    db_session.execute(
        update(Campaign)
        .where(Campaign.id.in_(list(campaign_ids)), Campaign.status.in_(ACTIVE))
        .values(status=Status.failed.value, error=message, finished_at=utcnow())
    )


def shard_counts(*, db_session: Session, scope_filter) -> tuple[int, int]:
    """(done, total) shards matching ``scope_filter`` (a SQL condition)."""
    done = func.sum(case((Shard.status == ShardStatus.done.value, 1), else_=0))
    row = db_session.execute(select(func.count(), done).where(scope_filter)).one()
    return int(row[1] or 0), int(row[0] or 0)


def progress(*, db_session: Session, campaign: Campaign) -> dict:
    if campaign.phase1_key:
        p1_done, p1_total = shard_counts(db_session=db_session, scope_filter=Shard.scope == phase1_scope(campaign.phase1_key))
    else:
        p1_done = p1_total = 0
    if campaign.motion_set_key:
        sweep_done, sweep_total = shard_counts(db_session=db_session, scope_filter=Shard.scope == sweep_scope(campaign.motion_set_key))
    else:
        sweep_done = sweep_total = 0
    of_kind = lambda kind: shard_counts(db_session=db_session, scope_filter=(Shard.campaign_id == campaign.id) & (Shard.kind == kind))
    p2_done, p2_total = of_kind("phase2")
    report_done, _ = of_kind("report")
    report_total = len(campaign.spec.get("environments", {}).get("densities", []))
    phase = Phase(campaign.phase)
    fraction = sum(_WEIGHTS.get(p, 0.0) for p in _ORDER[: _ORDER.index(phase)])
    if phase is Phase.prepare and sweep_total:
        fraction += _WEIGHTS[Phase.prepare] * sweep_done / sweep_total
    elif phase is Phase.phase1 and p1_total:
        fraction += _WEIGHTS[Phase.phase1] * p1_done / p1_total
    elif phase is Phase.phase2 and p2_total:
        # A density's report section follows its shards within the Phase 2 share.
        fraction += _WEIGHTS[Phase.phase2] * (p2_done + report_done) / (p2_total + report_total)
    return {
        "prepare": {"done": sweep_done, "total": sweep_total},
        "phase1": {"done": p1_done, "total": p1_total, "reused": campaign.phase1_reused},
        "phase2": {"done": p2_done, "total": p2_total},
        "report": {"done": report_done, "total": report_total},
        "fraction": round(min(1.0, fraction), 4),
    }


def file_names(*, db_session: Session, campaign_id: str) -> list[str]:
    return list(
        db_session.scalars(
            select(CampaignFile.name).where(CampaignFile.campaign_id == campaign_id).order_by(CampaignFile.name)
        )
    )


def get_file(*, db_session: Session, campaign_id: str, name: str) -> CampaignFile | None:
    return db_session.get(CampaignFile, (campaign_id, name))


def media_type(name: str) -> str:
    suffix = name[name.rfind(".") :] if "." in name else ""
    return MEDIA_TYPES.get(suffix, "application/octet-stream")


# ---------------------------------------------------------------- admission, storage, deletion

_SUBMIT_LOCK = 0x0CEF_0002  # PostgreSQL advisory lock class of the per-owner submit lock


def lock_submissions(*, db_session: Session, owner_id: int | None) -> None:
    """Serialize one owner's submissions until the transaction ends, so concurrent POSTs
    cannot all count the same active campaigns: a transaction-scoped advisory lock on
    PostgreSQL; on SQLite ``BEGIN IMMEDIATE``, which takes the database's write lock
    before the count (pysqlite would otherwise count outside any transaction)."""
    connection = db_session.connection()
    if connection.dialect.name == "postgresql":
        connection.execute(text("SELECT pg_advisory_xact_lock(:k, :owner)"), {"k": _SUBMIT_LOCK, "owner": owner_id or 0})
    elif connection.dialect.name == "sqlite":
        raw = connection.connection.driver_connection
        if not raw.in_transaction:
            raw.execute("BEGIN IMMEDIATE")  # waits (busy timeout) while another writer holds it


def stored_bytes(*, db_session: Session, owner_id: int | None | _Any) -> int:
    """What an owner's campaigns store: bundle files plus shard results (Phase 1 shards
    count for the campaign that created them). Content-keyed artifacts are shared by
    campaigns and not charged to anyone."""
    owned = _owned(select(Campaign.id), owner_id)
    files = db_session.scalar(select(func.coalesce(func.sum(CampaignFile.size), 0)).where(CampaignFile.campaign_id.in_(owned)))
    shards = db_session.scalar(select(func.coalesce(func.sum(func.coalesce(func.length(Shard.result), Shard.result_size)), 0))
                               .where(Shard.campaign_id.in_(owned)))
    return int(files or 0) + int(shards or 0)


def artifact_keys(spec: dict, digest: str) -> set[str]:
    """Every content-keyed artifact a campaign reads or writes, from its stored canonical
    spec, and the counts keys its placement maps are named by (counts themselves stay in
    the Phase 2 shard rows; see :func:`delete`)."""
    from cefsim.spec import density_label
    from cefsim.store import environments_key, motion_set_key

    from ..artifacts import keys

    parsed = CampaignSpec.model_validate(spec)
    ms_spec, env = spec["motion_set"], spec["environments"]
    ms = motion_set_key(spec["robot"], ms_spec["poses"], ms_spec["motions"], ms_spec["grid"], ms_spec["seed"])
    found = {ms, keys.roadmap_key(ms), keys.image_key(parsed, ms), keys.access_key(parsed, ms),
             keys.phase1_key(parsed, ms)}
    for value in env["densities"]:
        label = density_label(value)
        found |= {keys.plan_key(parsed, label, ms), keys.counts_key(parsed, label, ms),
                  environments_key(spec["robot"], ms_spec["grid"], value, env["count"], env["seed"])}
        if parsed.mode != "exhaustive":  # the plans of later Phase-2 rounds
            found |= {keys.plan_key(parsed, label, ms, r) for r in range(1, parsed.max_rounds)}
    return found


def delete(*, db_session: Session, campaign: Campaign) -> dict:
    """Remove a finished, failed or cancelled campaign and what only it uses: its files,
    shards and the artifacts no other campaign's spec names. Rows of shared scopes
    (a motion set's sweep, a Phase 1) it created pass to another campaign using them.
    Returns what was removed: ``{"files", "shards", "artifacts"}`` counts."""
    from ..artifacts import service as artifact_store
    from ..artifacts.models import Artifact

    others = db_session.scalars(select(Campaign).where(Campaign.id != campaign.id)).all()
    used_elsewhere: set[str] = set()
    for other in others:
        used_elsewhere |= artifact_keys(other.spec, other.spec_digest)
    mine = artifact_keys(campaign.spec, campaign.spec_digest) - used_elsewhere
    for scope_of, key in ((sweep_scope, campaign.motion_set_key), (phase1_scope, campaign.phase1_key)):
        if not key:
            continue
        heir = next((o.id for o in sorted(others, key=lambda o: o.created_at)
                     if (o.motion_set_key if scope_of is sweep_scope else o.phase1_key) == key), None)
        if heir is not None:
            db_session.execute(update(Shard).where(Shard.campaign_id == campaign.id, Shard.scope == scope_of(key))
                               .values(campaign_id=heir))
    stored_results = db_session.scalars(select(Shard.result_path).where(
        Shard.campaign_id == campaign.id, Shard.result_path.is_not(None))).all()
    removed = {
        "files": db_session.execute(delete_rows(CampaignFile).where(CampaignFile.campaign_id == campaign.id)).rowcount,
        "shards": db_session.execute(delete_rows(Shard).where(Shard.campaign_id == campaign.id)).rowcount,
        "artifacts": 0,
    }
    gone = [Artifact.key.in_(sorted(mine))] if mine else []
    # an mcu campaign's event parts, plans and counts live under its Phase 1 / plan keys
    gone += [Artifact.key.startswith(versioned("events", f"{key}/"), autoescape=True) for key in mine]
    if campaign.phase1_key in mine:  # its parts' summaries (results.part_summary_key)
        gone.append(Artifact.key.startswith(f"{campaign.phase1_key}/summary/", autoescape=True))
    for counts in (key for key in mine if key.startswith("counts.")):  # the placement maps made from them
        gone.append(and_(Artifact.key.startswith("placement.", autoescape=True),
                         Artifact.key.contains(f"/{counts}/", autoescape=True)))
    artifact_files = []
    for condition in gone:
        artifact_files += artifact_store.stored_paths(db_session=db_session, condition=condition)
        removed["artifacts"] += db_session.execute(delete_rows(Artifact).where(condition)).rowcount
    db_session.execute(delete_rows(Campaign).where(Campaign.id == campaign.id))
    from .files import remove, remove_shard_results

    remove(campaign.id)
    remove_shard_results(stored_results)
    artifact_store.remove_files(artifact_files)
    return removed
