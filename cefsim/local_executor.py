"""The in-process executor of the campaign graph (:mod:`cefsim.steps`, SPEC §13).

:func:`cefsim.local_executor.run_campaign` (``cefsim run``, studies, the benches) runs a
campaign by walking the same declaration the service's executor
(``services.worker.pipeline``) runs. The walk starts at ``start`` and passes messages
``(kind, row)``; for each message it

- checks that the graph declares ``kind`` and that the sender's ``next`` lists it
  (:class:`GraphError` otherwise),
- cuts the kind's rows by its ``shard`` rule (``blocks``: :func:`~cefsim.campaign.sweep_ranges`;
  ``motions``: the campaign's motion ranges, :func:`~cefsim.campaign.motion_shards` or a
  reused Phase 1's; ``density``: one row per density; ``one``: the campaign itself),
- runs the kind's handler (:data:`HANDLERS`, one per declared kind, checked against the
  graph at import), whose work is the ``cefsim.campaign`` function the kind names in
  ``compute`` (looked up by that name when it runs, :meth:`Walk.compute`),
- and, for a row kind with a declared ``merge``, once every row of the group landed,
  runs the kind's merge (:data:`MERGES`), which sends the next kinds.

The extra work of mcu campaigns (SPEC §15) is done inside the same steps as the service
does it: the event Phase 1 of a range beside ``phase1_shard``, the event plan beside
``plan_density``, the event Phase 2 of a range beside round-0 ``phase2_shard``, the
event section beside ``report_density``.

One process, one message at a time, depth first (a sent message runs before the ones
sent earlier): a density's plan, Phase 2 rounds and report section run before the next
density's plan, as ``cefsim run`` always ordered them. Rows' parts go to a
:class:`~cefsim.campaign.SpillDir` as they are made and are read back one at a time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from . import campaign as cc
from . import steps
from .phase1 import as_parts
from .spec import CampaignSpec
from .store import ArtifactStore
from .study import Study, StudyCampaign
from .study_report import study_bundle
from .cost import shard_count

START = "start"
# The motion set is swept as one block-aligned range in process (one process, nobody to
# share the rows with; generate_motion_set sweeps it so): ``n_shards`` cuts Phase 1 and 2.
SWEEP_RANGES = 1


class GraphError(RuntimeError):
    """The walk met a kind or a transition :mod:`cefsim.steps` does not declare."""


def _kind(name: str):
    """The step kind ``name`` as :mod:`cefsim.steps` declares it now."""
    step = steps.STEP.get(name)
    if step is None:
        raise GraphError(f"step kind {name!r} is not declared in cefsim.steps")
    return step


@dataclass(frozen=True)
class Row:
    """One row of a row kind: its ``index`` among the rows its shard rule cuts, motions
    ``[start, stop)`` (``blocks`` and ``motions`` rules), its ``density`` (``density``
    rule; Phase 2 rows carry theirs) and Phase 2 ``round``."""

    index: int
    start: int = 0
    stop: int = 0
    density: str | None = None
    round: int = 0


Message = tuple[str, Row | None]


@dataclass
class _Density:
    """What the walk knows of one density so far."""

    index: int
    envs: object = None
    plans: list = field(default_factory=list)  # one Phase2Plan per round
    names: list = field(default_factory=list)  # spilled Phase 2 parts, every round
    bounds: list = field(default_factory=list)  # their site ranges
    measured: object = None  # Phase2Tally of the current round's shards
    totals: object = None  # Phase2Tally of the rounds so far
    counts: object = None  # Phase2Parts, once the rounds are over
    mcu_plan: object = None
    mcu_names: list = field(default_factory=list)
    section: dict | None = None


class Walk:
    """One in-process campaign run: the state the steps build, and the walk over them.

    ``trace`` lists every message run as ``(sender, kind)`` (``sender`` ``None`` for the
    first ``start``), in the order run."""

    def __init__(self, spec, *, store=None, n_shards=None, progress=None, spill=None, reuse=None):
        self.spec, self.store, self.n_shards, self.progress = spec, store, n_shards, progress
        self.spill = cc.SpillDir() if spill is None else spill
        self.reuse = reuse if reuse is not None and cc.phase1_identity(reuse.spec) == cc.phase1_identity(spec) else None
        self.mcu = cc.is_mcu(spec)
        self.trace: list[tuple[str | None, str]] = []
        self.roadmap = self.motion_set = self.image = self.phase1 = self.ranges = None
        self.reused = False  # Phase 1 taken from ``reuse``
        self.swept: dict[int, object] = {}  # sweep rows' parts by index, until assembled
        self.phase1_summaries: dict[int, object] = {}
        self.mcu_summaries: dict[int, object] = {}
        self.mcu_parts = None
        self.densities = {label: _Density(d) for d, label in enumerate(spec.density_labels())}
        self._landed: dict[tuple, set[int]] = {}
        self.report = self.results = None

    # --- the walk ----------------------------------------------------------------------

    def run(self, out_dir: str | Path | None = None):
        """Walk the graph from ``start`` to ``finalize``; ``(report, CampaignResults)``."""
        self.out_dir = out_dir
        todo: list[tuple[str | None, str, Row | None]] = [(None, START, None)]
        while todo:
            sender, kind, row = todo.pop()
            step = self.declared(sender, kind)
            self.trace.append((sender, kind))
            sent = self.step(step, row)
            todo += reversed([(kind, k, r) for k, r in sent])
        if self.report is None:
            raise GraphError("the walk ended before finalize: a step sent nothing it should have")
        return self.report, self.results

    @staticmethod
    def declared(sender: str | None, kind: str):
        """The declared step ``kind``, if ``sender`` may send it (``None``: the walk's start)."""
        step = _kind(kind)
        if sender is None and kind != START:
            raise GraphError(f"the walk starts at {START!r}, not {kind!r}")
        if sender is not None and kind not in steps.STEP[sender].next:
            raise GraphError(f"step {sender} sent {kind}, which cefsim.steps does not declare "
                             f"(its next: {list(steps.STEP[sender].next)})")
        if kind not in HANDLERS:
            raise GraphError(f"step kind {kind!r} has no in-process handler")
        return step

    def step(self, step, row: Row | None) -> list[Message]:
        """Run one message: a campaign step, or a row (then its kind's merge, if it was the
        last of its group)."""
        if step.unit == "campaign":
            return HANDLERS[step.name](self, step)
        if row is None:
            raise GraphError(f"step {step.name} is a row step: a message names one of its rows")
        sent = HANDLERS[step.name](self, step, row) or []
        if step.merge is None:
            return sent
        if sent:
            raise GraphError(f"row step {step.name} merges its rows: only the merge may send")
        key = self._group(step, row)
        landed = self._landed.setdefault(key, set())
        landed.add(row.index)
        if len(landed) < len(self.rows(step.name, row.density, row.round)):
            return []
        del self._landed[key]
        return MERGES[step.name](self, step, row)

    @staticmethod
    def _group(step, row: Row) -> tuple:
        """Rows merged together: a ``density`` rule's rows are the campaign's densities;
        other rules' rows are one fan-out (per density and round for Phase 2)."""
        if step.shard == "density":
            return (step.name,)
        return step.name, row.density, row.round

    def rows(self, kind: str, density: str | None = None, round: int = 0) -> list[Row]:
        """The rows of ``kind`` its declared shard rule cuts (for ``density``, ``round``)."""
        rule = _kind(kind).shard
        if rule == "blocks":
            ranges = cc.sweep_ranges(self.roadmap.n_motions, self.roadmap.grid, SWEEP_RANGES)
        elif rule == "motions":
            ranges = self.ranges
        elif rule == "density":
            return [Row(i, density=label) for i, label in enumerate(self.densities)]
        else:
            raise GraphError(f"step {kind}: shard rule {rule!r} cuts no rows")
        return [Row(i, a, b, density, round) for i, (a, b) in enumerate(ranges)]

    def send(self, kind: str, density: str | None = None, round: int = 0) -> list[Message]:
        """Messages for ``kind``: the campaign (``one``), the row of ``density``
        (``density`` rule, when given), or every row its rule cuts."""
        rule = _kind(kind).shard
        if rule == "one":
            return [(kind, None)]
        rows = self.rows(kind, density, round)
        if rule == "density" and density is not None:
            rows = [r for r in rows if r.density == density]
        return [(kind, r) for r in rows]

    @staticmethod
    def compute(step) -> Callable:
        """The ``cefsim.campaign`` function the step declares (looked up by name now)."""
        if step.compute is None:
            raise GraphError(f"step {step.name} declares no compute function")
        return getattr(cc, step.compute)

    def say(self, stage: str) -> Callable[[int, int], None]:
        progress = self.progress
        return (lambda done, total: progress(stage, done, total)) if progress else (lambda done, total: None)

    # --- results -------------------------------------------------------------------------

    def campaign_results(self):
        labels = list(self.densities)
        ds = self.densities
        mcu = None
        if self.mcu_parts is not None:
            mcu = cc.McuResults(self.mcu_parts, {label: ds[label].mcu_plan for label in labels},
                                {label: self.mcu_counts(label) for label in labels})
        return cc.CampaignResults(
            self.spec, self.motion_set, self.image, self.phase1,
            {label: ds[label].envs for label in labels}, {label: ds[label].plans[0] for label in labels},
            {label: ds[label].counts for label in labels},
            {label: len(ds[label].plans) for label in labels} if self.spec.mode != "exhaustive" else None,
            mcu,
        )

    def mcu_counts(self, label: str):
        return cc.McuCountsParts(self.ranges, self.spill.loader(self.densities[label].mcu_names, cc.McuCounts))


# --- handlers: one per declared kind ---------------------------------------------------------


def _start(w: Walk, step) -> list[Message]:
    """The motion set (reused, stored, or swept by ``sweep_shard`` rows, which send
    ``start`` again), the image (the step's compute), then Phase 1 rows — or ``plan`` when
    Phase 1 is reused (mcu: the event Phase 1 rows still run)."""
    spec = w.spec
    if w.reuse is not None:
        w.motion_set, w.image = w.reuse.motion_set, w.reuse.image
        w.phase1, w.reused = as_parts(w.reuse.phase1, w.reuse.image), True
        w.ranges = w.phase1.ranges
        w.say("phase 1")(len(w.ranges), len(w.ranges))
        return w.send("phase1_shard") if w.mcu else w.send("plan")
    if w.motion_set is None:
        ms = spec.motion_set
        key = cc.motion_set_key(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed)
        path = w.store.path(key, "motion_set") if w.store is not None else None
        if path is not None and path.exists():
            w.motion_set = cc.MotionSet.from_bytes(path.read_bytes())
        else:
            # one stage over poses then motions (total = poses + motions), as prepare_motion_set
            say, total = w.say("motion set"), ms.poses + ms.motions
            w.roadmap = cc.prepare_roadmap(spec, lambda done, _: say(done, total))
            return w.send("sweep_shard")
    w.image = w.compute(step)(spec, w.motion_set, w.say("image"))

    n = w.motion_set.n_motions
    w.ranges = cc.motion_shards(n, w.n_shards or shard_count(n))
    return w.send("phase1_shard")


def _sweep_shard(w: Walk, step, row: Row) -> None:
    ms = w.spec.motion_set
    say, offset, total = w.say("motion set"), ms.poses + row.start, ms.poses + ms.motions
    w.swept[row.index] = w.compute(step)(w.roadmap, row.start, row.stop, lambda done, _: say(offset + done, total))


def _sweep_landed(w: Walk, step, row: Row) -> list[Message]:
    """assemble_motion_set over the swept parts in motion order, stored, then ``start``."""
    motion_set = cc.assemble_motion_set(w.roadmap, [w.swept.pop(i) for i in sorted(w.swept)])
    if w.store is not None:
        ms = w.spec.motion_set
        key = cc.motion_set_key(w.spec.robot, ms.poses, ms.motions, ms.grid, ms.seed)
        motion_set = w.store.get_or_create(key, lambda: motion_set, cc.MotionSet)
    w.motion_set, w.roadmap = motion_set, None
    return w.send("start")


def _phase1_shard(w: Walk, step, row: Row) -> None:
    """Phase 1 of the row's motions (unless reused), spilled; mcu: beside it, the event
    Phase 1 of the same range (SPEC §15), spilled."""
    n = len(w.ranges)
    if not w.reused:
        part = w.compute(step)(w.image, w.motion_set, row.start, row.stop)
        w.phase1_summaries[row.index] = cc.Phase1Summary.of(part)
        w.spill.put(f"phase1-{row.index}.npz", part)
        del part
        w.say("phase 1")(row.index + 1, n)
    if w.mcu:
        part = cc.mcu_phase1_shard(w.spec, w.image, w.motion_set, row.start, row.stop)
        w.mcu_summaries[row.index] = cc.McuSummary.of(part)
        w.spill.put(f"mcu-phase1-{row.index}.npz", part)
        del part
        w.say("event phase 1")(row.index + 1, n)


def _phase1_landed(w: Walk, step, row: Row) -> list[Message]:
    """The parts stay spilled; their summaries index them (Phase1Parts, McuParts)."""
    n = len(w.ranges)
    if not w.reused:
        w.phase1 = cc.Phase1Parts(w.ranges, [w.phase1_summaries[i] for i in range(n)],
                                  w.spill.loader([f"phase1-{i}.npz" for i in range(n)], cc.Phase1Result),
                                  w.image.indptr)
    if w.mcu:
        w.mcu_parts = cc.McuParts(w.ranges, [w.mcu_summaries[i] for i in range(n)],
                                  w.spill.loader([f"mcu-phase1-{i}.npz" for i in range(n)], cc.McuPart))
    w.phase1_summaries, w.mcu_summaries = {}, {}
    return w.send("plan")


def _plan(w: Walk, step) -> list[Message]:
    """Phase 2 fan-out: a plan row per density."""
    return w.send("plan_density")


def _plan_density(w: Walk, step, row: Row) -> list[Message]:
    """The density's environments and round-0 plan (mcu: its event plan beside), then its
    round-0 Phase 2 rows."""
    spec, label = w.spec, row.density
    d = w.densities[label]
    d.envs = cc.prepare_environments(spec, label, w.store, w.say(f"environments {label}"))
    d.plans = [w.compute(step)(spec, label, w.phase1, w.image, d.envs)]
    if w.mcu:
        d.mcu_plan = cc.mcu_plan_density(spec, label, w.mcu_parts, d.envs)
    return w.send("phase2_shard", label, 0)


def _phase2_shard(w: Walk, step, row: Row) -> None:
    """Counts of the round's plan in the row's motions, spilled, with the shard's tally;
    mcu, round 0: the event Phase 2 of the same range beside (events have one round)."""
    label, r, i, n = row.density, row.round, row.index, len(w.ranges)
    d = w.densities[label]
    plan = d.plans[r]
    name = f"counts-{d.index}-r{r}-{i}.npz" if r else f"counts-{d.index}-{i}.npz"
    part = w.compute(step)(plan, w.image, w.motion_set, d.envs, row.start, row.stop, w.phase1)
    w.spill.put(name, part)
    d.names.append(name)
    d.bounds.append(cc.site_bounds(w.image, row.start, row.stop))
    if (t := cc.shard_tally(plan, w.phase1, part, w.image, row.start, row.stop)) is not None:
        d.measured = t if d.measured is None else d.measured + t
    del part
    # one stage over every round (more may follow): done only after the last
    w.say(f"phase 2 {label}")(r * n + i + 1, (r + 1) * n + 1)
    if w.mcu and r == 0:
        d.mcu_names.append(f"mcu-counts-{d.index}-{i}.npz")
        w.spill.put(d.mcu_names[-1], cc.mcu_phase2_shard(w.spec, d.mcu_plan, w.image, w.motion_set, d.envs,
                                                         w.mcu_parts, row.start, row.stop))
        w.say(f"event phase 2 {label}")(i + 1, n)


def _phase2_landed(w: Walk, step, row: Row) -> list[Message]:
    """A round is measured: the next round, decided from the integer tallies of the rounds
    so far (SPEC §6), or — the rounds over — the density's report row."""
    label = row.density
    d = w.densities[label]
    if d.plans[-1].mode != "exhaustive":  # exhaustive: one round, everything is measured
        d.totals = d.measured if d.totals is None else d.totals + d.measured
        d.measured = None
        later = cc.next_density_round(w.spec, label, d.plans, w.phase1, w.image, d.totals)
        if later is not None:
            d.plans.append(later)
            return w.send("phase2_shard", label, row.round + 1)
    w.say(f"phase 2 {label}")(len(d.names), len(d.names))
    d.counts = cc.Phase2Parts(d.bounds, w.spill.loader(d.names, cc.Phase2Counts))
    return w.send("report_density", label)


def _report_density(w: Walk, step, row: Row) -> None:
    """The density's report section (mcu: with the SPEC §15 numbers, as the service's)."""
    spec, label = w.spec, row.density
    d = w.densities[label]
    # the tally from the shards' tallies, as the service's report step (no pass over the parts)
    totals = cc.density_tally(d.plans[0], lambda: d.totals, w.phase1, w.image, len(d.plans))
    section = w.compute(step)(spec, w.image, w.phase1, d.plans[0], d.counts, d.envs, None, rounds=len(d.plans),
                              totals=totals)
    if w.mcu:
        models = cc.single_bit_models(w.image, w.phase1, d.plans[0], d.counts, totals)
        section = cc.mcu_density_report(spec, w.image, section, w.mcu_parts, d.mcu_plan, w.mcu_counts(label), d.envs,
                                        models)
    d.section = section


def _reports_landed(w: Walk, step, row: Row) -> list[Message]:
    return w.send("finalize")


def _finalize(w: Walk, step) -> list[Message]:
    """The density sections joined into report.json; the SPEC §11 bundle to ``out_dir``."""
    spec = w.spec
    sections = {label: d.section for label, d in w.densities.items()}
    w.report = w.compute(step)(spec, w.motion_set, w.image, w.phase1, sections)
    w.results = results = w.campaign_results()
    if w.out_dir is not None:
        writers = cc.bundle_writers(results, w.report, bits=False)
        out = cc.write_bundle(w.out_dir, writers)
        names = [*writers, cc.bits_name(spec)]
        cc.write_bits(results, out / cc.bits_name(spec))
        if results.mcu is not None:
            names.append(cc.events_name(spec))
            cc.write_events(results, out / cc.events_name(spec))
        cc.write_checksums(out, names)
    return []


# One handler per step kind of the graph (campaign steps: ``(walk, step)``; row steps:
# ``(walk, step, row)``), and a merge per row kind that declares one; checked at import.
HANDLERS: dict[str, Callable] = {
    "start": _start, "sweep_shard": _sweep_shard, "phase1_shard": _phase1_shard, "plan": _plan,
    "plan_density": _plan_density, "phase2_shard": _phase2_shard, "report_density": _report_density,
    "finalize": _finalize,
}
MERGES: dict[str, Callable] = {
    "sweep_shard": _sweep_landed, "phase1_shard": _phase1_landed, "phase2_shard": _phase2_landed,
    "report_density": _reports_landed,
}


def check_handlers() -> None:
    """Every declared kind has a handler here, every row kind with a merge a merge."""
    if set(HANDLERS) != set(steps.STEP):
        raise GraphError(f"cefsim.local_executor handles {sorted(HANDLERS)}, "
                         f"cefsim.steps declares {sorted(steps.STEP)}")
    merged = {kind.name for kind in steps.STEPS if kind.unit == "row" and kind.merge is not None}
    if set(MERGES) != merged:
        raise GraphError(f"cefsim.local_executor merges {sorted(MERGES)}, "
                         f"cefsim.steps declares merges of {sorted(merged)}")


check_handlers()


def run(spec, out_dir=None, *, store=None, n_shards=None, progress=None, spill=None, reuse=None):
    """:func:`cefsim.local_executor.run_campaign`'s walk: ``(report, results, walk)``."""
    walk = Walk(spec, store=store, n_shards=n_shards, progress=progress, spill=spill, reuse=reuse)
    report, results = walk.run(out_dir)
    return report, results, walk


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path | None = None,
    *,
    store: ArtifactStore | None = None,
    n_shards: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    spill: cc.SpillDir | None = None,
    reuse: cc.CampaignResults | None = None,
) -> tuple[dict, cc.CampaignResults]:
    """Run a whole campaign in process; write the bundle to ``out_dir`` if given.

    ``progress(stage, done, total)`` is called as the work advances. Phase 1 and Phase 2
    run in ``n_shards`` motion ranges (default: as the service shards,
    :func:`cefsim.cost.shard_count`) whose results go to ``spill`` (default: a temporary
    directory that lives as long as ``results`` read from it); the number of shards
    never changes a result. ``reuse``: results of an earlier campaign; if it has the
    same Phase 1 (:func:`cefsim.campaign.phase1_identity`), its motion set, image and Phase 1 are taken.

    The campaign is run by walking :mod:`cefsim.steps` (:func:`run` above):
    the same kinds, compute functions and transitions the service's executor runs.
    """
    cc.check_spec(spec)
    report, results, _ = run(spec, out_dir, store=store, n_shards=n_shards, progress=progress, spill=spill, reuse=reuse)
    return report, results


def run_study(
    study: Study,
    out_dir: str | Path | None = None,
    *,
    store=None,
    n_shards: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    on_campaign: Callable[[StudyCampaign, dict], None] | None = None,
) -> dict[str, bytes]:
    """Run every campaign of the study once (by content) and return the study bundle
    ``{report.json, report.html, table.csv}``; written to ``out_dir`` if given, with each
    campaign's report.json under ``campaigns/<id>/``.

    ``store``: an :class:`~cefsim.store.ArtifactStore` shared by the campaigns (motion
    sets and environments are built once); campaigns with the same Phase 1 compute it once. ``on_campaign(campaign, report)`` is called
    after each campaign (the bench times them).
    """
    unique = study.unique
    for c in unique:
        cc.check_spec(c.spec)
    # Campaigns sharing a Phase 1 run one after the other and take it from the previous
    # one (the service shares it by content key); the bundle does not depend on the order.
    first = {}
    for c in unique:
        first.setdefault(cc.phase1_identity(c.spec), len(first))
    unique = sorted(unique, key=lambda c: first[cc.phase1_identity(c.spec)])
    reports: dict[str, dict] = {}
    previous = None
    for i, c in enumerate(unique):
        say = None
        if progress is not None:
            label = f"[{i + 1}/{len(unique)}] " + " ".join(f"{v}" for v in c.axis_values.values())
            say = lambda stage, done, total, label=label: progress(f"{label} {stage}", done, total)
        report, previous = run_campaign(c.spec, None, store=store, n_shards=n_shards, progress=say, reuse=previous)
        reports[c.campaign_id] = report
        if out_dir is not None:
            target = Path(out_dir) / "campaigns" / c.campaign_id
            target.mkdir(parents=True, exist_ok=True)
            (target / "report.json").write_bytes(cc.report_json_bytes(report))
        if on_campaign is not None:
            on_campaign(c, report)
    files = study_bundle(study, reports)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            (out / name).write_bytes(data)
    return files
