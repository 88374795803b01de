"""Campaign steps shared by ``cefsim run`` (in process) and the Celery workers.

A campaign is: motion set → memory image → Phase 1 (sharded by motion range) →
per density: environments → Phase 2 plan → Phase 2 (sharded by motion range) →
report and the SPEC §11 bundle. Every step is a pure function of its inputs, and every
intermediate result has ``to_bytes``/``from_bytes``, so a worker can persist a shard,
die, and another worker can carry on. Shards merge in motion order over integer
counts, so the number of shards never changes a result.
"""

from __future__ import annotations

import io
import json
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import BinaryIO

import numpy as np

from . import content as _content
from . import phase1 as _phase1
from .accelerators import Image, access_counts, encode_image, get_accelerator
from .analysis import (
    Phase2Counts,
    Phase2Plan,
    assemble_report,
    build_report,
    density_figure,
    density_placement,
    density_section,
    plan_phase2,
    render_html,
    run_phase2_shard,
)
from .environments import EnvironmentSet, generate_environments
from .reachability import check_spec
from .motion_set import (
    MotionSet,
    Roadmap,
    SweptPart,
    assemble_motion_set,
    generate_motion_set,
    generate_roadmap,
    sweep_ranges,
    sweep_roadmap,
)
from .analysis.phase2 import Phase2Parts, Phase2Tally, density_tally, first_round_plan, next_round_plan
from .analysis.phase2 import tally as phase2_tally
from .analysis.phase2 import group_estimates
from .analysis.report import density_models, report_json_bytes, spec_round_config
from .phase1 import BitsParquetWriter, Phase1Parts, Phase1Result, Phase1Summary, run_phase1
from . import mcu as _mcu
from .mcu import McuCounts, McuCountsParts, McuPart, McuParts, McuPlan, McuResults, McuSummary, is_mcu
from .spec import CampaignSpec
from .store import ArtifactStore, environments_key, motion_set_key
from .analysis.phase2 import as_counts_parts

__all__ = [
    "CampaignResults", "EnvironmentSet", "Image", "MotionSet", "Phase1Result", "Phase2Counts", "Phase2Plan",
    "Roadmap", "SweptPart", "assemble_motion_set", "prepare_roadmap", "sweep_ranges", "sweep_shard",
    "access_counts", "assemble_report", "bundle_files", "bundle_writers", "check_spec", "density_figure", "density_report",
    "environments_key", "finish_report", "get_accelerator",
    "merge_phase1", "merge_phase2", "motion_set_key", "motion_shards", "phase1_shard", "phase2_shard", "placement",
    "plan_density", "prepare_environments", "prepare_image", "prepare_motion_set", "report_json_bytes",
    "write_bundle", "write_checksums", "CHECKSUMS", "checksums_json",
]

Progress = Callable[[int, int], None] | None


def prepare_motion_set(spec: CampaignSpec, store: ArtifactStore | None = None, progress: Progress = None) -> MotionSet:
    """The spec's motion set, built once per content key and reused."""
    ms = spec.motion_set
    build = lambda: generate_motion_set(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed, progress=progress)
    if store is None:
        return build()
    key = motion_set_key(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed)
    return store.get_or_create(key, build, MotionSet)


def prepare_roadmap(spec: CampaignSpec, progress: Progress = None) -> Roadmap:
    """Poses and edges of the spec's motion set; :func:`sweep_shard` over
    :func:`sweep_ranges` and :func:`assemble_motion_set` give what
    :func:`prepare_motion_set` builds in one go, byte for byte. ``progress(done, poses)``
    counts the poses sampled."""
    ms = spec.motion_set
    return generate_roadmap(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed, progress)


def sweep_shard(roadmap: Roadmap, start: int, stop: int, progress: Progress = None) -> SweptPart:
    """Swept spaces of motions ``[start, stop)``, a range from :func:`sweep_ranges`."""
    return sweep_roadmap(roadmap, start, stop, progress)


def prepare_environments(
    spec: CampaignSpec, label: str, store: ArtifactStore | None = None, progress: Progress = None
) -> EnvironmentSet:
    """The environments of one density of the spec (``label`` from ``spec.density_labels()``)."""
    density = _density_value(spec, label)
    env = spec.environments
    build = lambda: generate_environments(
        spec.robot, spec.motion_set.grid, density, env.count, env.seed, progress=progress
    )
    if store is None:
        return build()
    key = environments_key(spec.robot, spec.motion_set.grid, density, env.count, env.seed)
    return store.get_or_create(key, build, EnvironmentSet)


def prepare_image(spec: CampaignSpec, motion_set: MotionSet, progress: Progress = None) -> Image:
    """The accelerator's memory image of the motion set (SPEC §4)."""
    return encode_image(spec.accelerator, motion_set, progress, spec.accelerator_options.address_bits)


def motion_shards(n_motions: int, n_shards: int) -> list[tuple[int, int]]:
    """Split ``range(n_motions)`` into at most ``n_shards`` contiguous, near-equal ranges."""
    n_shards = max(1, min(int(n_shards), int(n_motions)))
    bounds = np.linspace(0, n_motions, n_shards + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def phase1_shard(image: Image, motion_set: MotionSet, start: int, stop: int, progress: Progress = None) -> Phase1Result:
    """Phase 1 (CEF of every stored bit) for motions ``[start, stop)``."""
    return run_phase1(image, motion_set, start, stop, progress)


def merge_phase1(parts: Sequence[Phase1Result]) -> Phase1Result:
    """Merge Phase 1 shards given in motion order."""
    return Phase1Result.merge(list(parts))


def plan_density(spec: CampaignSpec, label: str, phase1: Phase1Result, image: Image, envs: EnvironmentSet) -> Phase2Plan:
    """The deterministic Phase 2 plan of one density: round 0 of its rounds (SPEC §6)."""
    plan = plan_phase2(
        spec.mode,
        phase1,
        image,
        envs.n_environments,
        confidence=spec.confidence,
        error_margin=spec.error_margin,
        M=spec.M,
        expected_p=spec.expected_p,
        m_policy=spec.m_policy,
        seed=_density_seed(spec, label),
    )
    return first_round_plan(plan, phase1, image, density_round_config(spec, label))


def density_round_config(spec: CampaignSpec, label: str):
    """The round configuration of one density (its sampling seed, the spec's caps)."""
    return spec_round_config(spec, _density_seed(spec, label))


def round_tally(plan: Phase2Plan, phase1, counts, image: Image) -> Phase2Tally:
    """Integer tally of one round's counts (a Phase2Parts of that round's shards)."""
    return phase2_tally(plan, phase1, counts, image)


def shard_tally(plan: Phase2Plan, phase1, counts: Phase2Counts, image: Image, start: int, stop: int) -> Phase2Tally | None:
    """Integer tally of one Phase 2 shard's counts (motions ``[start, stop)``); a round's
    shard tallies add up to :func:`round_tally` of the round, so the next round is decided
    from small per-shard summaries. ``None`` for exhaustive plans (one round)."""
    if plan.mode == "exhaustive":
        return None
    lo, hi = site_bounds(image, start, stop)
    return Phase2Tally.of(plan, _phase1.as_parts(phase1, image).rows_between(lo, hi), counts)


def next_density_round(spec: CampaignSpec, label: str, plans: Sequence[Phase2Plan], phase1, image: Image,
                       totals: Phase2Tally) -> Phase2Plan | None:
    """The plan of the round after ``plans`` (rounds 0…r of one density, whose tallies
    add up to ``totals``), or ``None`` when the density's rounds are over. Decided from
    ``totals`` alone (small); the sites are mapped from Phase 1 part by part."""
    return next_round_plan(list(plans), phase1, image, density_round_config(spec, label), totals)


def phase2_shard(
    plan: Phase2Plan, image: Image, motion_set: MotionSet, envs: EnvironmentSet, start: int, stop: int, phase1=None
) -> Phase2Counts:
    """Phase 2 SDC-C counts of the plan's sites in motions ``[start, stop)`` (exhaustive:
    of ``phase1``'s rows there, a Phase1Result or Phase1Parts)."""
    return run_phase2_shard(plan, image, motion_set, envs, start, stop, phase1)


def mcu_phase1_shard(spec: CampaignSpec, image: Image, motion_set: MotionSet, start: int, stop: int,
                     progress: Progress = None) -> McuPart:
    """mcu campaigns (SPEC §15): event Phase 1 and SEC-DED residual Phase 1 of motions
    ``[start, stop)``, beside :func:`phase1_shard` of the same range."""
    return _mcu.mcu_phase1_shard(spec, image, motion_set, start, stop, progress)


def mcu_plan_density(spec: CampaignSpec, label: str, parts: McuParts, envs: EnvironmentSet) -> McuPlan:
    """One density's event sampling plan (per-size inclusion thresholds), from the event
    Phase 1 summaries alone."""
    return _mcu.mcu_plan(spec, label, parts.summary, envs.n_environments)


def mcu_phase2_shard(spec: CampaignSpec, plan: McuPlan, image: Image, motion_set: MotionSet, envs: EnvironmentSet,
                     parts: McuParts, start: int, stop: int) -> McuCounts:
    """SDC-C of the plan's events (unprotected and under SEC-DED) in motions ``[start, stop)``."""
    return _mcu.mcu_phase2_shard(spec, plan, image, motion_set, envs, parts, start, stop)


def single_bit_models(image: Image, phase1, plan: Phase2Plan, counts, totals: Phase2Tally | None = None) -> Callable:
    """The per-bit models of one density's single-bit analysis, as its report section
    builds them: ``models()`` yields one per report block (``totals``: the density's tally
    if known, else read from the parts). An mcu campaign's size 1 (SPEC §15)."""
    if totals is None:
        totals = phase2_tally(plan, phase1, counts, image)
    return density_models(plan, phase1, counts, image, group_estimates(plan, totals=totals), totals)


def mcu_density_report(spec: CampaignSpec, image: Image, section: dict, parts: McuParts, plan: McuPlan,
                       counts: McuCountsParts, envs: EnvironmentSet, single_models: Callable) -> dict:
    """The density section of an mcu campaign: ``section`` (single-bit, from
    :func:`density_report`) with the SPEC §15 numbers in its headline fields and ``mcu``;
    ``single_models`` (:func:`single_bit_models`) the same density's single-bit per-bit models."""
    return _mcu.merge_section(section, _mcu.mcu_section(spec, image, parts, plan, counts, envs, section, single_models))


def site_bounds(image: Image, start: int, stop: int) -> tuple[int, int]:
    """Fault-site range ``[lo, hi)`` of motions ``[start, stop)``."""
    return int(image.indptr[start]) * image.word_bits, int(image.indptr[stop]) * image.word_bits


class SpillDir:
    """Parts of a campaign run in process, written to a directory and read back when
    needed, so that ``cefsim run`` holds one part at a time (not the ~10 GB of Phase-1
    rows of PUMA 761 × A1)."""

    def __init__(self, root: str | Path | None = None):
        self._tmp = tempfile.TemporaryDirectory(prefix="cefsim-parts-", dir=root)
        self.root = Path(self._tmp.name)  # removed when the last reader of a part is gone

    def put(self, name: str, obj) -> None:
        (self.root / name).write_bytes(obj.to_bytes())

    def loader(self, names: Sequence[str], kind) -> Callable[[int], object]:
        names = list(names)
        return lambda i: kind.from_bytes((self.root / names[i]).read_bytes())



def merge_phase2(parts: Sequence[Phase2Counts]) -> Phase2Counts:
    """Merge Phase 2 shards given in motion order."""
    return Phase2Counts.merge(list(parts))


@dataclass(frozen=True)
class CampaignResults:
    """Everything a finished campaign produced, ready for the report and the bundle."""

    spec: CampaignSpec
    motion_set: MotionSet
    image: Image
    phase1: Phase1Parts | Phase1Result
    environments: Mapping[str, EnvironmentSet]
    plans: Mapping[str, Phase2Plan]  # round 0 of each density
    counts: Mapping[str, Phase2Parts | Phase2Counts]  # every round's counts
    rounds: Mapping[str, int] | None = None  # Phase-2 rounds measured per density (default 1)
    mcu: McuResults | None = None  # fault_model mcu: event Phase 1 parts, plans and counts (SPEC §15)


def density_report(
    spec: CampaignSpec,
    image: Image,
    phase1: Phase1Result,
    plan: Phase2Plan,
    counts: Phase2Counts,
    envs: EnvironmentSet,
    access: np.ndarray,
    rounds: int = 1,
    totals: Phase2Tally | None = None,
) -> dict:
    """One density's section of report.json; ``access`` from :func:`access_counts`;
    ``plan`` round 0, ``counts`` of all ``rounds``; ``totals`` their tally if known
    (:func:`cefsim.analysis.phase2.density_tally`), else read from the parts.
    Densities are independent: the service builds them in parallel, then
    :func:`assemble_report` joins them in the spec's order."""
    return density_section(spec, image, phase1, plan, counts, envs.density_percent, access, rounds=rounds, envs=envs,
                           totals=totals)


def finish_report(results: CampaignResults) -> dict:
    """report.json content (SPEC §11). No times, paths or hostnames: same spec, same bytes."""
    if results.mcu is not None:  # per density, as the service builds it
        spec, image, m = results.spec, results.image, results.mcu
        rounds = dict(results.rounds or {})
        sections = {}
        for label, envs in results.environments.items():
            plan, counts = results.plans[label], results.counts[label]
            totals = phase2_tally(plan, results.phase1, counts, image)  # one pass for the section and its models
            single = density_report(spec, image, results.phase1, plan, counts, envs, None, rounds=rounds.get(label, 1),
                                    totals=totals)
            models = single_bit_models(image, results.phase1, plan, counts, totals)
            sections[label] = mcu_density_report(spec, image, single, m.parts, m.plans[label], m.counts[label], envs,
                                                 models)
        return assemble_report(spec, results.motion_set, image, results.phase1, sections)
    # access frequency is measured on each density's environments (density_section), so
    # the motion set's own reads (a word array) are not computed
    return build_report(
        results.spec, results.motion_set, dict(results.environments), results.image, results.phase1,
        dict(results.plans), dict(results.counts), None, dict(results.rounds or {}),
    )


def placement(
    spec: CampaignSpec,
    image: Image,
    motion_set: MotionSet,
    phase1: Phase1Result,
    plan: Phase2Plan,
    counts: Phase2Counts,
    heuristic: str,
    budget: float | int,
    envs: EnvironmentSet | None = None,
    mcu: tuple[McuParts, McuPlan, McuCountsParts] | None = None,
) -> dict:
    """Placement map (SPEC §8) for one density: the structures, by motion and address,
    that go into protected memory for ``budget`` (a fraction of bits, or a bit count),
    with the FIT left — on the same FIT scale and orderings as the report's curves
    (``envs``: the density's environments, on which access frequency is measured).
    ``mcu`` (an mcu campaign's event parts, the density's event plan and counts): on the
    event-aware scores and FIT, as the report's ``mcu`` curves."""
    if mcu is not None:
        return _mcu.mcu_placement(spec, image, *mcu, single_bit_models(image, phase1, plan, counts), heuristic, budget,
                                  envs)
    access = None
    if heuristic == "access_frequency" and envs is None:
        access = access_counts(image, motion_set)
    return density_placement(spec, image, phase1, plan, counts, heuristic, budget, access=access, envs=envs)


def bundle_writers(
    results: CampaignResults, report: dict, density_figures: Mapping[str, str] | None = None, *, bits: bool = True
) -> dict[str, Callable[[BinaryIO], None]]:
    """The SPEC §11 bundle as ``{file name: write(binary file)}``, in bundle order: each
    function streams its file into the target (the image of jaco2 at G = 64 × A4 is
    1 GB: no file is held whole in memory). ``density_figures``: :func:`density_figure`
    of some densities, already drawn. ``bits=False`` leaves out ``bits-<A>.parquet`` and
    ``events-<A>.parquet`` (GBs at paper scale; their writers take a path)."""
    acc = results.spec.accelerator
    writers: dict[str, Callable[[BinaryIO], None]] = {"motion_set.npz": results.motion_set.write,
                                                      f"image-{acc}.npz": results.image.write}
    if bits:
        writers[bits_name(results.spec)] = lambda f: write_bits(results, f)
    if bits and results.mcu is not None:
        writers[events_name(results.spec)] = lambda f: write_events(results, f)
    report_json, html = report_json_bytes(report), render_html(report, density_figures).encode()
    writers["report.json"] = lambda f: f.write(report_json)
    writers["report.html"] = lambda f: f.write(html)
    for label, envs in results.environments.items():
        writers[f"environments-{label}.npz"] = envs.write
    return writers


def bundle_files(
    results: CampaignResults, report: dict, density_figures: Mapping[str, str] | None = None, *, bits: bool = True
) -> dict[str, bytes]:
    """:func:`bundle_writers`' files as ``{file name: bytes}`` (small campaigns, tests)."""
    files = {}
    for name, write in bundle_writers(results, report, density_figures, bits=bits).items():
        buf = io.BytesIO()
        write(buf)
        files[name] = buf.getvalue()
    files[CHECKSUMS] = checksums_json(_content.checksums(files))
    return files


# SPEC §11: the SHA-256 of each bundle file's bytes and of its content (cefsim.content).
CHECKSUMS = "checksums.json"


def checksums_json(entries: Mapping[str, Mapping[str, str]]) -> bytes:
    """``checksums.json`` from ``{file: {"sha256": ..., "content_sha256": ...}}`` of every
    other bundle file (:func:`cefsim.content.checksums`)."""
    return (json.dumps({name: dict(entries[name]) for name in sorted(entries)}, indent=1) + "\n").encode()


def write_checksums(out_dir: str | Path, names: Sequence[str]) -> None:
    """Write ``checksums.json`` into a bundle folder, over its files ``names``."""
    out = Path(out_dir)
    (out / CHECKSUMS).write_bytes(checksums_json(_content.checksums({name: out / name for name in names})))


def bits_name(spec: CampaignSpec) -> str:
    return f"bits-{spec.accelerator}.parquet"


def events_name(spec: CampaignSpec) -> str:
    return _mcu.events_name(spec)


def write_events(results: CampaignResults, target) -> None:
    """Write ``events-<A>.parquet`` (SPEC §15) of an mcu campaign, part by part."""
    _mcu.write_events(target, results.spec, results.image, results.mcu)


def write_bits(results: CampaignResults, target) -> None:
    """Write ``bits-<A>.parquet`` (SPEC §11) to a path or binary file, report block by
    block with each density's counts of the block (bounded memory, same bytes however
    the campaign was sharded)."""
    image = results.image
    parts = _phase1.as_parts(results.phase1, image)
    counts = {f"sdc_{label}": _counts_parts(c, image) for label, c in results.counts.items()}
    m = results.mcu  # mcu: the bit CEF averaged over the events touching the bit (SPEC §15)
    writer = BitsParquetWriter(target, image, list(counts), ("bit_cef",) if m is not None else ())
    for start, stop in _phase1.report_block_motions(image):  # blocks, not parts: a part can be 10⁷ rows
        lo, hi = site_bounds(image, start, stop)
        rows = replace(parts.rows_between(lo, hi), motions=(start, stop))
        floats = None if m is None else {"bit_cef": _mcu.bit_cef_part(results.spec, image, m.parts, start, stop)}
        writer.write(rows, {name: c.rows_between(lo, hi) for name, c in counts.items()}, floats)
    writer.close()


def _counts_parts(counts, image: Image) -> Phase2Parts:

    return as_counts_parts(counts, image.fault_sites)


def phase1_identity(spec: CampaignSpec) -> tuple:
    """What a campaign's motion set, image and Phase 1 depend on: campaigns equal in it
    share them (as the service shares them by content key)."""
    return spec.robot, spec.motion_set.model_dump_json(), spec.accelerator_variant()


def write_bundle(out_dir: str | Path, writers: Mapping[str, Callable[[BinaryIO], None]]) -> Path:
    """Write bundle files (:func:`bundle_writers`) into ``out_dir`` (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, write in writers.items():
        with open(out / name, "wb") as f:
            write(f)
    return out


def _density_value(spec: CampaignSpec, label: str) -> str | float:
    for value in spec.environments.densities:
        if (value if isinstance(value, str) else f"{float(value):g}") == label:
            return value
    raise KeyError(label)


def _density_seed(spec: CampaignSpec, label: str) -> np.random.SeedSequence:
    """Phase 2 sampling stream of one density: spec seed + the density's position."""
    return np.random.SeedSequence([spec.seed, spec.density_labels().index(label)])
