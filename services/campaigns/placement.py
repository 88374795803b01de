"""Placement maps (SPEC §8) of a finished campaign, from its stored artifacts.

The computation is ``cefsim.campaign.placement``, the same path the report's curves take
(same FIT scale, same seeded orderings); this module only loads what it needs.
"""

from __future__ import annotations

from functools import lru_cache

from cefsim import campaign as cc
from cefsim.spec import CampaignSpec

from ..artifacts import service as artifacts
from ..artifacts.keys import counts_key, image_key, motion_set_key, phase1_key, plan_key


def _need(key: str, kind):
    obj = artifacts.load(key, kind)
    if obj is None:
        raise LookupError(f"artifact {key} is missing")
    return obj


@lru_cache(maxsize=8)
def _inputs(spec_json: str, density: str):
    """The decoded artifacts of one density, kept across requests (they are immutable)."""
    spec = CampaignSpec.model_validate_json(spec_json)
    ms_key = motion_set_key(spec)
    return (
        spec,
        _need(image_key(spec, ms_key), cc.Image),
        _need(ms_key, cc.MotionSet),
        _need(phase1_key(spec, ms_key), cc.Phase1Result),
        _need(plan_key(spec, density), cc.Phase2Plan),
        _need(counts_key(spec, density), cc.Phase2Counts),
    )


def placement(spec: CampaignSpec, density: str, heuristic: str, budget: float | int) -> dict:
    """Placement map for one density and heuristic; ``budget`` a fraction (float) or bits (int)."""
    return {"density": density, **cc.placement(*_inputs(spec.model_dump_json(), density), heuristic, budget)}
