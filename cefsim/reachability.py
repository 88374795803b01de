"""Which obstacle densities a robot's environments can reach on a grid (SPEC §3), and the
up-front refusal of a spec that asks for another one.

The built-in robots' intervals come from a table (``data/density_ranges.json``, made by
``python -m cefsim.reachability`` and checked against the live computation in the tests),
so the API can refuse a spec without importing the simulator; other robots compute it
(``cefsim.environments.reachable_density_range``).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from .errors import require
from .spec import DENSITY_PRESETS, CampaignSpec

TABLE = Path(__file__).with_name("data") / "density_ranges.json"
GRIDS = (8, 16, 32, 64, 128)


@lru_cache(maxsize=1)
def _table() -> dict:
    return json.loads(TABLE.read_text()) if TABLE.exists() else {}


def reachable_density_range(robot: str, grid: int) -> tuple[float, float]:
    """Reachable mean occupancy ``(low, high)`` in percent."""
    entry = _table().get("ranges", {}).get(robot, {}).get(str(int(grid)))
    if entry is not None:
        return float(entry[0]), float(entry[1])
    from .environments import reachable_density_range as compute  # deferred: the API imports this module light

    return compute(robot, grid)


def check_spec(spec: CampaignSpec) -> None:
    """Refuse, before any work starts, what a later step would refuse: a density that the
    robot's obstacles cannot reach on this grid."""
    low, high = reachable_density_range(spec.robot, spec.motion_set.grid)
    for value in spec.environments.densities:
        label, target = (value, DENSITY_PRESETS[value]) if isinstance(value, str) else (f"{float(value):g}", float(value))
        require(
            low <= target <= high,
            "environments.densities",
            f"{label} ({target:g} %) cannot be reached by {spec.robot} obstacles at grid {spec.motion_set.grid}",
            f"{low:.3g} to {high:.3g} percent",
        )


def build_table(robots) -> dict:
    from .environments import reachable_density_range as compute  # deferred: the API imports this module light
    from .store import GEOMETRY_VERSION  # deferred: as above

    return {"geometry_version": GEOMETRY_VERSION,
            "ranges": {robot: {str(g): list(compute(robot, g)) for g in GRIDS} for robot in robots}}


if __name__ == "__main__":
    from .robots import ROBOTS

    TABLE.write_text(json.dumps(build_table(ROBOTS), indent=1, sort_keys=True) + "\n")
    print(f"wrote {TABLE}")
