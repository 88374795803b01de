"""Convex solids bounding mesh and cylinder collision shapes (SPEC §1, §16).

A solid is its hull vertices plus a set of half-spaces ``n · x <= d`` (unit ``n``). The
normals come from the convex hull's facets (qhull via scipy), but each offset is
recomputed as ``d = max_v n · v`` over the *original* points, so every half-space
contains every point whatever the normal's rounding: the intersection of any such
half-spaces contains the convex hull, hence the mesh. Keeping only the largest facets
(:data:`MAX_PLANES`) loosens the solid a little and never breaks containment.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

# Half-spaces kept per solid: the hull facets of largest area (coplanar facets merged).
# Fewer planes make the voxelizer faster; any subset stays conservative.
MAX_PLANES = 64
# Sides of the regular prism circumscribed about a cylinder (faces touch the cylinder,
# so the prism is at most 1/cos(π/16) − 1 ≈ 2 % wider).
CYLINDER_SIDES = 16


def hull_planes(points: np.ndarray, max_planes: int = MAX_PLANES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hull vertices ``(V, 3)``, unit normals ``(F, 3)`` and offsets ``(F,)`` of ``points`` ``(n, 3)`` m.

    Raises ``ValueError`` when the points span no volume and no plane either
    (fewer than 3 distinct points).
    """
    points = np.asarray(points, dtype=np.float64)
    try:
        hull = ConvexHull(points)
    except QhullError:
        # Flat or nearly flat: joggle the input; offsets below are exact anyway.
        try:
            hull = ConvexHull(points, qhull_options="QJ")
        except QhullError as exc:
            raise ValueError(f"the points span no solid ({exc.args[0].splitlines()[0]})") from None
    normals = hull.equations[:, :3]
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    tri = points[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    # Merge coplanar facets (same normal to 1e-9) and sum their areas.
    key = np.round(normals, 9)
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    merged_area = np.bincount(inverse, weights=area, minlength=len(unique))
    first = np.full(len(unique), -1)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    order = np.lexsort((np.arange(len(unique)), -merged_area))[:max_planes]
    chosen = normals[first[order]]
    vertices = points[np.unique(hull.vertices)]
    offsets = (vertices @ chosen.T).max(axis=0)
    return vertices, chosen, offsets


def cylinder_points(radius: float, length: float, n_sides: int = CYLINDER_SIDES) -> np.ndarray:
    """Corners ``(2·n_sides, 3)`` m of the regular prism circumscribed about the cylinder of
    ``radius`` and ``length`` along local z, centred at the origin (pybullet's convention)."""
    angle = 2 * np.pi * (np.arange(n_sides) + 0.5) / n_sides
    r = radius / np.cos(np.pi / n_sides)
    ring = np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)
    half = 0.5 * length
    return np.concatenate([np.column_stack([ring, np.full(n_sides, -half)]), np.column_stack([ring, np.full(n_sides, half)])])
