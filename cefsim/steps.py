"""The campaign as a graph of step kinds, declared once (SPEC §13).

Each :class:`StepKind` says what one message of that kind names (a campaign or one of
its rows), how its rows are cut, which ``cefsim.campaign`` function does its work, which
versioned artifact it makes (``cefsim.versions``), how the results of its rows are
combined, whose campaigns wait on a row, and which kinds it may send next. The service's
executor (``services.worker.pipeline``) has one handler per kind, checked against this
declaration at import, and refuses a transition the graph does not declare; the
in-process executor (:mod:`cefsim.local_executor`, behind
:func:`cefsim.local_executor.run_campaign`) walks the same declaration: rows cut by ``shard``,
work by ``compute`` (looked up by name), ``merge`` when a group's rows landed, on along
``next``, with one handler per kind, and refuses an undeclared kind or transition.

This module imports nothing of the simulator, so the API can read the graph.
"""

from __future__ import annotations

from dataclasses import dataclass

from .versions import STEP_VERSIONS


@dataclass(frozen=True)
class StepKind:
    """One kind of pipeline step.

    ``unit``: what a message of this kind names — ``"campaign"`` (a campaign id) or
    ``"row"`` (the id of a shard row the step claims, computes and writes once).
    ``waits``: whose campaigns depend on one of its rows (content sharing) —
    ``"motion_set"`` (every campaign waiting for that motion set), ``"phase1"`` (every
    campaign on that Phase 1 key) or ``"campaign"`` (its own campaign only).
    ``shard``: how its rows are cut — ``"blocks"`` (block-aligned motion ranges,
    :func:`cefsim.campaign.sweep_ranges`), ``"motions"`` (motion ranges,
    :func:`cefsim.campaign.motion_shards`; Phase 2 rows again per round), ``"density"``
    (one row per density) or ``"one"`` (the campaign itself).
    ``compute``: the ``cefsim.campaign`` function doing the step's work (``None`` for
    pure control steps). ``makes``: the kind of versioned artifact it stores (a key of
    :data:`cefsim.versions.STEP_VERSIONS`) or ``None``. ``merge``: how its rows'
    results are combined — always small summaries, never all rows in one array.
    ``next``: the kinds it may send. ``row``: for ``unit="row"`` kinds, the ``kind`` of
    the shard rows it computes (``sweep``, ``phase1``, ``plan``, ``phase2``, ``report``).
    """

    name: str
    does: str
    unit: str
    waits: str
    shard: str
    compute: str | None
    makes: str | None
    merge: str | None
    next: tuple[str, ...]
    row: str | None = None

    @property
    def version(self) -> int | None:
        """Version of the code behind the artifact it makes (part of its content key)."""
        return STEP_VERSIONS.get(self.makes) if self.makes else None


STEPS: tuple[StepKind, ...] = (
    StepKind("start", "prepare", unit="campaign", waits="campaign", shard="one",
             compute="prepare_image", makes="image", merge=None,
             next=("sweep_shard", "phase1_shard", "plan", "start")),  # start: a motion set already swept
    StepKind("sweep_shard", "a motion-set shard", unit="row", waits="motion_set", shard="blocks",
             compute="sweep_shard", makes=None,  # the motion set is geometry (cefsim.store.GEOMETRY_VERSION)
             merge="assemble_motion_set: swept parts in motion order",
             next=("start",), row="sweep"),
    StepKind("phase1_shard", "a phase 1 shard", unit="row", waits="phase1", shard="motions",
             compute="phase1_shard", makes="phase1",
             merge="Phase1Index: per-part CEF-group histograms and site bounds; the rows stay in their parts",
             next=("plan",), row="phase1"),
    StepKind("plan", "phase 2 planning", unit="campaign", waits="campaign", shard="one",
             compute=None, makes=None, merge=None,
             next=("plan_density", "phase2_shard", "report_density", "finalize")),
    StepKind("plan_density", "phase 2 planning", unit="row", waits="campaign", shard="density",
             compute="plan_density", makes="plan", merge=None,
             next=("phase2_shard",), row="plan"),
    StepKind("phase2_shard", "a phase 2 shard", unit="row", waits="campaign", shard="motions",
             compute="phase2_shard", makes="counts",
             merge="Phase2Tally: integer tallies per CEF group, which decide the next round",
             next=("phase2_shard", "report_density"), row="phase2"),
    StepKind("report_density", "the report", unit="row", waits="campaign", shard="density",
             compute="density_report", makes=None,
             merge="per-structure sums and curves over report blocks of the image",
             next=("finalize",), row="report"),
    StepKind("finalize", "the report", unit="campaign", waits="campaign", shard="one",
             compute="assemble_report", makes=None, merge="density sections joined into report.json",
             next=()),
)

STEP: dict[str, StepKind] = {kind.name: kind for kind in STEPS}
BY_ROW: dict[str, StepKind] = {kind.row: kind for kind in STEPS if kind.row}  # a shard row's kind → its step
ORDER: tuple[str, ...] = tuple(kind.name for kind in STEPS)

# Not a step of the graph: sends again whatever an active campaign waits for (after a
# redelivery, at worker start, when a campaign stalls); it may send any kind.
RECONCILE = "reconcile"


def check_graph() -> None:
    """Every ``next`` names a declared kind, every row step names its row kind (once), and
    every kind is reachable from ``start``."""
    for kind in STEPS:
        if (kind.unit == "row") != (kind.row is not None):
            raise ValueError(f"step {kind.name}: unit {kind.unit!r} and row kind {kind.row!r} disagree")
        unknown = set(kind.next) - set(STEP)
        if unknown:
            raise ValueError(f"step {kind.name} sends undeclared kinds {sorted(unknown)}")
    rows = [kind.row for kind in STEPS if kind.row]
    if len(set(rows)) != len(rows):
        raise ValueError(f"two steps compute the same row kind: {sorted(rows)}")
    seen, todo = set(), ["start"]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo += STEP[name].next
    if seen != set(STEP):
        raise ValueError(f"steps unreachable from start: {sorted(set(STEP) - seen)}")


check_graph()
