"""Content keys of the artifacts a campaign uses. Equal keys, equal bytes: the motion set
key comes from cefsim (it includes the geometry version); the rest derive from it or from
the spec digest, of which the Phase 2 plan and counts are pure functions, and each
carries the version of the step that makes it (``cefsim.versions``)."""

from __future__ import annotations

import hashlib

from cefsim.spec import CampaignSpec
from cefsim.versions import versioned


def motion_set_key(spec: CampaignSpec) -> str:
    from cefsim import campaign as cc  # heavy import, only where cefsim work happens

    ms = spec.motion_set
    return cc.motion_set_key(spec.robot, ms.poses, ms.motions, ms.grid, ms.seed)


def roadmap_key(motion_set_key: str) -> str:
    """Poses and edges of a motion set, stored while its swept spaces are computed."""
    return f"roadmap/{motion_set_key}"


def image_key(spec: CampaignSpec, motion_set_key: str) -> str:
    """The accelerator's image of the motion set; A3 at a non-default address width has
    its own key (``spec.accelerator_variant()``, e.g. ``image.v1/A3-a9/…``)."""
    return versioned("image", f"{_variant(spec)}/{motion_set_key}")


def access_key(spec: CampaignSpec, motion_set_key: str) -> str:
    """Reads per word of the image in one query per motion (``cefsim.campaign.access_counts``)."""
    return versioned("access", f"{versioned('image', _variant(spec))}/{motion_set_key}")


def phase1_key(spec: CampaignSpec, motion_set_key: str) -> str:
    """Single bit flips: shared by every campaign of the motion set and accelerator. An mcu
    campaign (SPEC §15) has its own per fault model: its Phase 1 shards also run the event
    engine (parts under :func:`mcu_phase1_key`)."""
    key = versioned("phase1", f"{versioned('image', _variant(spec))}/{motion_set_key}")
    if spec.fault_model.kind == "single":
        return key
    model = hashlib.sha256(spec.fault_model.model_dump_json().encode()).hexdigest()[:16]
    return f"{key}/mcu-{model}"


def mcu_phase1_key(spec: CampaignSpec, motion_set_key: str, start: int, stop: int) -> str:
    """Event Phase 1 part (``cefsim.mcu.McuPart``) of motions ``[start, stop)``; its
    summary under ``…/summary``."""
    return versioned("events", f"{phase1_key(spec, motion_set_key)}/{int(start)}-{int(stop)}")


def mcu_plan_key(spec: CampaignSpec, density: str, ms_key: str | None = None) -> str:
    """One density's event sampling plan (``cefsim.mcu.McuPlan``)."""
    return versioned("events", f"{plan_key(spec, density, ms_key)}/plan")


def mcu_counts_key(spec: CampaignSpec, density: str, start: int, stop: int, ms_key: str | None = None) -> str:
    """Event SDC-C counts (``cefsim.mcu.McuCounts``) of one density's motions ``[start, stop)``."""
    return versioned("events", f"{plan_key(spec, density, ms_key)}/counts/{int(start)}-{int(stop)}")


def _variant(spec: CampaignSpec) -> str:
    # A spec, not its accelerator name: the name alone would let A3 images of different
    # address widths share a key.
    if not isinstance(spec, CampaignSpec):
        raise TypeError(f"artifact keys take the CampaignSpec, not {type(spec).__name__}")
    return spec.accelerator_variant()


def plan_key(spec: CampaignSpec, density: str, ms_key: str | None = None, round: int = 0) -> str:
    """``ms_key``: the spec's motion-set key if known (the API has it on the campaign row
    and does not import the simulator to compute it). ``round``: the Phase-2 round
    (SPEC §6); round 0 has the key of before rounds existed, round r ≥ 1 ``…/round=<r>``."""
    key = versioned("plan", f"{phase1_key(spec, ms_key or motion_set_key(spec))}/{spec.digest()}/{density}")
    return key if not round else f"{key}/round={int(round)}"


def counts_key(spec: CampaignSpec, density: str, ms_key: str | None = None) -> str:
    """Merged Phase 2 counts of one density (stored by the report step, read by placement)."""
    return versioned("counts", f"{plan_key(spec, density, ms_key)}")


def placement_key(spec: CampaignSpec, density: str, heuristic: str, budget: float | int, ms_key: str | None = None) -> str:
    """A placement map (JSON), computed by a worker on the first request for it."""
    kind = "bits" if isinstance(budget, int) else "fraction"
    return versioned("placement", f"{counts_key(spec, density, ms_key)}/{heuristic}/{kind}={budget!r}")
