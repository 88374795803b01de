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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
from .phase1 import Phase1Result, run_phase1
from .spec import CampaignSpec
from .store import ArtifactStore, environments_key, motion_set_key

__all__ = [
    "CampaignResults", "EnvironmentSet", "Image", "MotionSet", "Phase1Result", "Phase2Counts", "Phase2Plan",
    "Roadmap", "SweptPart", "assemble_motion_set", "prepare_roadmap", "sweep_ranges", "sweep_shard",
    "access_counts", "assemble_report", "bundle_files", "check_spec", "density_figure", "density_report",
    "environments_key", "finish_report", "get_accelerator",
    "merge_phase1", "merge_phase2", "motion_set_key", "motion_shards", "phase1_shard", "phase2_shard", "placement",
    "plan_density", "prepare_environments", "prepare_image", "prepare_motion_set", "report_json_bytes",
    "run_campaign", "write_bundle",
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


def prepare_roadmap(spec: CampaignSpec) -> Roadmap:
    """Poses and edges of the spec's motion set; :func:`sweep_shard` over
    :func:`sweep_ranges` and :func:`assemble_motion_set` give what
    :func:`prepare_motion_set` builds in one go, byte for byte."""
    ms = spec.motion_set
    return generate_roadmap(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed)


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
    """The deterministic Phase 2 plan of one density."""
    return plan_phase2(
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


def phase2_shard(
    plan: Phase2Plan, image: Image, motion_set: MotionSet, envs: EnvironmentSet, start: int, stop: int
) -> Phase2Counts:
    """Phase 2 SDC-C counts of the plan's sites in motions ``[start, stop)``."""
    return run_phase2_shard(plan, image, motion_set, envs, start, stop)


def merge_phase2(parts: Sequence[Phase2Counts]) -> Phase2Counts:
    """Merge Phase 2 shards given in motion order."""
    return Phase2Counts.merge(list(parts))


@dataclass(frozen=True)
class CampaignResults:
    """Everything a finished campaign produced, ready for the report and the bundle."""

    spec: CampaignSpec
    motion_set: MotionSet
    image: Image
    phase1: Phase1Result
    environments: Mapping[str, EnvironmentSet]
    plans: Mapping[str, Phase2Plan]
    counts: Mapping[str, Phase2Counts]


def density_report(
    spec: CampaignSpec,
    image: Image,
    phase1: Phase1Result,
    plan: Phase2Plan,
    counts: Phase2Counts,
    envs: EnvironmentSet,
    access: np.ndarray,
) -> dict:
    """One density's section of report.json; ``access`` from :func:`access_counts`.
    Densities are independent: the service builds them in parallel, then
    :func:`assemble_report` joins them in the spec's order."""
    return density_section(spec, image, phase1, plan, counts, envs.density_percent, access)


def finish_report(results: CampaignResults) -> dict:
    """report.json content (SPEC §11). No times, paths or hostnames: same spec, same bytes."""
    access = access_counts(results.image, results.motion_set)
    return build_report(
        results.spec, results.motion_set, dict(results.environments), results.image, results.phase1,
        dict(results.plans), dict(results.counts), access,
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
) -> dict:
    """Placement map (SPEC §8) for one density: the structures, by motion and address,
    that go into protected memory for ``budget`` (a fraction of bits, or a bit count),
    with the FIT left — on the same FIT scale and orderings as the report's curves."""
    access = access_counts(image, motion_set) if heuristic == "access_frequency" else None
    return density_placement(spec, image, phase1, plan, counts, heuristic, budget, access=access)


def report_json_bytes(report: dict) -> bytes:
    """The canonical serialization of report.json."""
    return (json.dumps(report, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()


def bundle_files(
    results: CampaignResults, report: dict, density_figures: Mapping[str, str] | None = None
) -> dict[str, bytes]:
    """The SPEC §11 bundle as ``{file name: bytes}``; the CLI writes it, the API serves it.
    ``density_figures``: :func:`density_figure` of some densities, already drawn."""
    acc = results.spec.accelerator
    files = {
        "motion_set.npz": results.motion_set.to_bytes(),
        f"image-{acc}.npz": results.image.to_bytes(),
        f"bits-{acc}.parquet": _bits_parquet(results),
        "report.json": report_json_bytes(report),
        "report.html": render_html(report, density_figures).encode(),
    }
    for label, envs in results.environments.items():
        files[f"environments-{label}.npz"] = envs.to_bytes()
    return files


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path | None = None,
    *,
    store: ArtifactStore | None = None,
    n_shards: int = 1,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[dict, CampaignResults]:
    """Run a whole campaign in process; write the bundle to ``out_dir`` if given.

    ``progress(stage, done, total)`` is called as the work advances.
    """
    check_spec(spec)

    def say(stage: str) -> Callable[[int, int], None]:
        return (lambda done, total: progress(stage, done, total)) if progress else (lambda done, total: None)

    motion_set = prepare_motion_set(spec, store, say("motion set"))
    image = prepare_image(spec, motion_set, say("image"))
    shards = motion_shards(motion_set.n_motions, n_shards)
    parts = []
    for i, (start, stop) in enumerate(shards):
        parts.append(phase1_shard(image, motion_set, start, stop))
        say("phase 1")(i + 1, len(shards))
    phase1 = merge_phase1(parts)
    environments, plans, counts = {}, {}, {}
    labels = spec.density_labels()
    for label in labels:
        envs = prepare_environments(spec, label, store, say(f"environments {label}"))
        plan = plan_density(spec, label, phase1, image, envs)
        density_parts = []
        for i, (start, stop) in enumerate(shards):
            density_parts.append(phase2_shard(plan, image, motion_set, envs, start, stop))
            say(f"phase 2 {label}")(i + 1, len(shards))
        environments[label], plans[label], counts[label] = envs, plan, merge_phase2(density_parts)
    results = CampaignResults(spec, motion_set, image, phase1, environments, plans, counts)
    report = finish_report(results)
    if out_dir is not None:
        write_bundle(out_dir, bundle_files(results, report))
    return report, results


def write_bundle(out_dir: str | Path, files: Mapping[str, bytes]) -> Path:
    """Write bundle files into ``out_dir`` (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (out / name).write_bytes(data)
    return out


def _density_value(spec: CampaignSpec, label: str) -> str | float:
    for value in spec.environments.densities:
        if (value if isinstance(value, str) else f"{float(value):g}") == label:
            return value
    raise KeyError(label)


def _density_seed(spec: CampaignSpec, label: str) -> np.random.SeedSequence:
    """Phase 2 sampling stream of one density: spec seed + the density's position."""
    return np.random.SeedSequence([spec.seed, spec.density_labels().index(label)])


def _bits_parquet(results: CampaignResults) -> bytes:
    buf = io.BytesIO()
    sdc = {f"sdc_{label}": counts for label, counts in results.counts.items()}
    _phase1.write_bits_parquet(buf, results.phase1, results.image, sdc)
    return buf.getvalue()
