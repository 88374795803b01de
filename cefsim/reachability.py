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

from .errors import ParameterError, require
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


def check_spec(spec: CampaignSpec, facts: dict | None = None) -> None:
    """Refuse, before any work starts, what a later step would refuse: a density that the
    robot's obstacles cannot reach on this grid. ``facts``: an uploaded robot's stored
    :func:`robot_facts` (the API passes them, so nothing is computed in its process)."""
    grid = spec.motion_set.grid
    fill = None
    entry = (facts or {}).get("grids", {}).get(str(int(grid)))
    if entry is not None:
        low, high, fill = float(entry["low"]), float(entry["high"]), float(entry["base_fill_percent"])
    else:
        low, high = reachable_density_range(spec.robot, grid)
    for value in spec.environments.densities:
        label, target = (value, DENSITY_PRESETS[value]) if isinstance(value, str) else (f"{float(value):g}", float(value))
        why = "" if fill is None else (f"; its base fills {fill:.0f} % of the grid and {label} needs {target:g} % "
                                       f"of the grid in obstacles outside it")
        require(
            low <= target <= high,
            "environments.densities",
            f"{label} ({target:g} %) cannot be reached by {spec.robot} obstacles at grid {grid}{why}",
            f"{low:.3g} to {high:.3g} percent" if high > 0 else "none: no obstacle clears the base at this grid",
        )


def robot_facts(robot, source=None) -> dict:
    """An uploaded robot's derived facts, computed once (at upload) and stored with it, so
    estimates, dry runs and submissions never sweep or generate anything: links, faces
    (triangles its meshes declare), its bounding box at the zero pose (m, base frame),
    reach, and per grid of :data:`GRIDS` the base's share of the grid and the reachable
    densities (:func:`cefsim.environments.density_facts`, bounded)."""
    import numpy as np

    from .environments import density_facts

    faces = 0
    if source is not None:
        import posixpath

        from .robots.urdf import _mesh_refs, count_triangles, parse_xml, resolve_mesh

        for ref in _mesh_refs(parse_xml(source.urdf)):
            kind = posixpath.splitext(ref)[1].lower().lstrip(".")
            faces += count_triangles(source.files[resolve_mesh(ref, source)], kind)
    frames = robot.fk(np.zeros((1, robot.dof)))[0]
    points = []
    c = robot.capsules
    for k in range(len(c.link)):
        t = frames[c.link[k]]
        for end in (c.p0[k], c.p1[k]):
            centre = t[:3, :3] @ end + t[:3, 3]
            points += [centre - c.radius[k], centre + c.radius[k]]
    b = robot.boxes
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    for k in range(len(b.link)):
        pose = frames[b.link[k]] @ b.pose[k]
        points += list((corners * b.half[k]) @ pose[:3, :3].T + pose[:3, 3])
    v = robot.convexes
    for k in range(len(v)):
        t = frames[v.link[k]]
        points += list(v.vertices[v.vertex_ptr[k]:v.vertex_ptr[k + 1]] @ t[:3, :3].T + t[:3, 3])
    pts = np.array(points).reshape(-1, 3)
    grids = {str(g): density_facts(robot, g) for g in GRIDS}
    return {
        "links": len(robot.link_names),
        "faces": int(faces),
        "bbox_m": [[round(float(x), 6) for x in pts.min(axis=0)], [round(float(x), 6) for x in pts.max(axis=0)]],
        "reach_m": round(float(robot.reach_m), 6),
        "content_sha256": robot.content_sha256,
        "base_fill_percent": round(grids["32"]["base_fill_percent"], 3),
        "grids": {g: {k: (round(x, 6) if isinstance(x, float) else x) for k, x in f.items()} for g, f in grids.items()},
    }


def check_facts(facts: dict) -> None:
    """Refuse at upload a robot none of whose grids leaves room for an obstacle (every
    density would be refused: it can never run a campaign)."""
    grids = facts["grids"]
    if not any(entry["room"] for entry in grids.values()):
        fills = ", ".join(f"{float(e['base_fill_percent']):.0f} % at {g}³" for g, e in grids.items())
        raise ParameterError("robot", f"no obstacle clears the base on any grid: the base fills {fills}",
                             "a base link that leaves room for obstacles (SPEC §3: none overlaps the base)")


def build_table(robots) -> dict:
    from .environments import reachable_density_range as compute  # deferred: the API imports this module light
    from .store import GEOMETRY_VERSION  # deferred: as above

    return {"geometry_version": GEOMETRY_VERSION,
            "ranges": {robot: {str(g): list(compute(robot, g)) for g in GRIDS} for robot in robots}}


if __name__ == "__main__":
    from .robots import ROBOTS

    TABLE.write_text(json.dumps(build_table(ROBOTS), indent=1, sort_keys=True) + "\n")
    print(f"wrote {TABLE}")
