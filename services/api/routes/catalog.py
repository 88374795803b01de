"""What a spec may ask for."""

from __future__ import annotations

from fastapi import APIRouter

from cefsim import spec as s
from cefsim.grid import GRID_ALLOWED, MAX_GRID, MIN_GRID

router = APIRouter(tags=["catalog"])


@router.get("/catalog")
def catalog() -> dict:
    """Robots, accelerators, densities, modes, mitigation heuristics and limits."""
    return {
        "robots": list(s.ROBOT_NAMES),
        "accelerators": list(s.ACCELERATOR_NAMES),
        "densities": {
            "presets": list(s.DENSITY_PRESET_NAMES),
            "percent": {"min": s.MIN_DENSITY_PERCENT, "max": s.MAX_DENSITY_PERCENT},
        },
        "modes": list(s.MODES),
        "m_policies": list(s.M_POLICIES),
        "heuristics": list(s.HEURISTICS),  # box_volume applies to A2 only
        "limits": {
            "poses": {"min": 2, "max": s.MAX_POSES},
            "motions": {"min": 1, "max": s.MAX_MOTIONS, "also": "at most poses·(poses−1)/2"},
            "grid": {"min": MIN_GRID, "max": MAX_GRID, "allowed": GRID_ALLOWED},
            "environments": {"min": 1, "max": s.MAX_ENVIRONMENTS},
            "densities": {"max": s.MAX_DENSITIES},
            "M": {"min": 1, "max": s.MAX_M},
            "seed": {"min": 0, "max": s.MAX_SEED},
            "address_bits": {"min": s.MIN_ADDRESS_BITS, "max": s.MAX_ADDRESS_BITS, "default": s.DEFAULT_ADDRESS_BITS,
                             "accelerators": list(s.ADDRESS_BITS_ACCELERATORS)},  # accelerator_options, SPEC §4
        },
        "defaults": s.CampaignSpec().canonical(),
    }
