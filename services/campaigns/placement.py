"""Placement maps (SPEC §8) of a finished campaign, from its stored artifacts.

cefsim.campaign has no placement step yet, so this assembles the inputs of
``cefsim.analysis.placement_map`` the way ``build_report`` does for the report's
curves (same FIT scale, same seeded orderings); see docs/service-needs.md.
"""

from __future__ import annotations

from functools import lru_cache

from cefsim.spec import CampaignSpec

from ..artifacts import service as artifacts
from ..artifacts.keys import counts_key, image_key, motion_set_key, phase1_key, plan_key


def _need(key: str, kind):
    obj = artifacts.load(key, kind)
    if obj is None:
        raise LookupError(f"artifact {key} is missing")
    return obj


@lru_cache(maxsize=8)
def _ordering_inputs(spec_json: str, density: str, heuristic: str):
    from cefsim import campaign as cc
    from cefsim.analysis import bit_probabilities, fit_per_probability, group_estimates, make_ordering

    spec = CampaignSpec.model_validate_json(spec_json)
    ms_key = motion_set_key(spec)
    image = _need(image_key(spec.accelerator, ms_key), cc.Image)
    phase1 = _need(phase1_key(spec.accelerator, ms_key), cc.Phase1Result)
    plan = _need(plan_key(spec, density), cc.Phase2Plan)
    counts = _need(counts_key(spec, density), cc.Phase2Counts)
    acc = cc.get_accelerator(spec.accelerator)
    reuse_n = spec.reuse_n if spec.reuse_n is not None else acc.reuse_n
    scale = fit_per_probability(int(acc.bits_cdm(image)), int(phase1.fault_sites), float(spec.fit_raw), int(reuse_n))
    model = bit_probabilities(plan, phase1, counts, group_estimates(plan, phase1, counts))
    if heuristic == "ideal":
        ordering = make_ordering("ideal", phase1=phase1, image=image, seed=spec.seed, ideal=model)
    else:
        access = cc.access_counts(image, _need(ms_key, cc.MotionSet)) if heuristic == "access_frequency" else None
        ordering = make_ordering(heuristic, phase1=phase1, image=image, seed=spec.seed,
                                 fields=acc.fields(image.grid), access=access)
    return model, ordering, image, scale


def placement(spec: CampaignSpec, density: str, heuristic: str, budget: float | int) -> dict:
    """``placement_map`` for one density and heuristic; ``budget`` a fraction (float) or bits (int)."""
    from cefsim.analysis import placement_map

    model, ordering, image, scale = _ordering_inputs(spec.model_dump_json(), density, heuristic)
    return {"density": density, **placement_map(model, ordering, image, scale, budget)}
