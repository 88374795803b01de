"""Placement maps (SPEC §8), computed by a worker, never by the API.

The API asks for one with :func:`request` (a ``cef.placement`` message) and serves the
JSON a worker stores under its content key (:func:`stored`): the per-bit models behind
a map need gigabytes at paper scale, which belong in a worker's memory budget, not in
the API's. A map is computed once per (counts, heuristic, budget) and kept; the worker reads the
campaign's Phase 1 and Phase 2 parts one at a time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from cefsim.errors import ParameterError
from cefsim.spec import CampaignSpec

from ..artifacts import service as artifacts
from ..artifacts.keys import placement_key


class PlacementFailed(Exception):
    """The worker could not compute the map; ``detail``: status, field, message, allowed."""

    def __init__(self, detail: dict):
        super().__init__(detail.get("message", "placement failed"))
        self.detail = detail


def key_of(spec: CampaignSpec, ms_key: str, density: str, heuristic: str, budget: float | int) -> str:
    return placement_key(spec, density, heuristic, budget, ms_key)


def stored(key: str) -> dict | None:
    """The stored map under ``key``, or None; raises :class:`PlacementFailed` for a stored failure."""
    blob = artifacts.load(key, artifacts.Json, cache=False)
    if blob is None:
        return None
    if "error" in blob.value:
        raise PlacementFailed(blob.value["error"])
    return blob.value


def fetch(campaign_id: str, key: str, density: str, heuristic: str, budget: float | int, *, wait: float,
          ask: Callable[[str, str, str, float | int], None]) -> dict | None:
    """The map under ``key``: stored, or asked of a worker (``ask(campaign_id, density,
    heuristic, budget)``, the API's ``enqueue_placement``) and waited for up to ``wait``
    seconds; None if it is not ready by then."""
    if (found := stored(key)) is not None:
        return found
    ask(campaign_id, density, heuristic, budget)
    deadline = time.monotonic() + wait
    while (found := stored(key)) is None and time.monotonic() < deadline:
        time.sleep(0.1)
    return found


def compute(campaign_id: str, spec: CampaignSpec, ms_key: str, density: str, heuristic: str, budget: float | int) -> dict:
    """The map itself (worker side): the same path as the report's curves, part by part."""
    from cefsim import campaign as cc

    from ..artifacts.keys import image_key, phase1_key, plan_key
    from .results import counts_parts, phase1_parts

    def need(key: str, kind):
        obj = artifacts.load(key, kind)
        if obj is None:
            raise LookupError(f"artifact {key} is missing")
        return obj

    image = need(image_key(spec, ms_key), cc.Image)
    inputs = (
        spec, image, need(ms_key, cc.MotionSet), phase1_parts(phase1_key(spec, ms_key), image),
        need(plan_key(spec, density, ms_key), cc.Phase2Plan), counts_parts(campaign_id, density, image),
    )
    envs = cc.prepare_environments(spec, density, artifacts.DatabaseArtifactStore())  # access frequency's workload
    mcu = None
    if cc.is_mcu(spec):  # SPEC §15: on the event-aware scores, as the report's mcu curves
        from ..artifacts.keys import mcu_plan_key
        from .results import mcu_counts_parts, mcu_parts

        mcu = (mcu_parts(spec, ms_key), need(mcu_plan_key(spec, density, ms_key), cc.McuPlan),
               mcu_counts_parts(spec, campaign_id, density))
    return {"density": density, **cc.placement(*inputs, heuristic, budget, envs, mcu=mcu)}


def store(key: str, result: dict | None = None, error: ParameterError | Exception | None = None) -> None:
    """Keep a computed map (or why it could not be computed) under ``key``."""
    if error is None:
        artifacts.save(key, artifacts.Json(result))
        return
    if isinstance(error, ParameterError):
        detail = {"status": 422, "field": error.field, "message": error.message, "allowed": error.allowed}
    else:  # stored data the worker could not use: a server failure, said without internals
        detail = {"status": 500, "field": "server", "allowed": None,
                  "message": f"the placement map could not be computed ({type(error).__name__}); the worker log has details"}
    artifacts.save(key, artifacts.Json({"error": detail}))
