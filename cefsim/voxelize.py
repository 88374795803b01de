"""Conservative voxelization of capsules, oriented boxes, convex solids and axis-aligned cuboids (numba).

Conventions are those of :mod:`cefsim.grid`: the grid spans ``[-reach, reach]³`` in
``G³`` voxels of side ``h = 2·reach/G``; voxel ``(x, y, z)`` has index ``x + G·y + G²·z``.

Conservative means: a voxel (a closed cube) is marked whenever the shape touches it.
Capsules are tested exactly (segment-to-cube distance against the radius); oriented
boxes with the separating-axis test. Convex solids (meshes, cylinders; see
:mod:`cefsim.robots.convex`) with a proven bound: a voxel is kept unless a grid axis or
one of the solid's supporting planes separates it (the separating-axis test without
the edge-edge axes; dropping candidate axes only keeps more voxels). Cheap sphere bounds around the voxel centre decide
most voxels before the exact test runs.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def segment_cube_distance2(a, d, lo, hi):
    """Squared distance between the segment ``a + t·d``, ``t ∈ [0, 1]``, and the box
    ``[lo, hi]`` (all ``(3,)`` m).

    The squared distance is a convex piecewise quadratic in ``t`` whose pieces change
    where a coordinate crosses a face plane; each piece is minimised in closed form.
    """
    ts = np.empty(8)
    ts[0], ts[1] = 0.0, 1.0
    n = 2
    for i in range(3):
        if d[i] != 0.0:
            for bound in (lo[i], hi[i]):
                t = (bound - a[i]) / d[i]
                if 0.0 < t < 1.0:
                    ts[n] = t
                    n += 1
    ts = np.sort(ts[:n])
    best = np.inf
    for k in range(n - 1):
        t0, t1 = ts[k], ts[k + 1]
        mid = 0.5 * (t0 + t1)
        # On this piece each active axis contributes (c + s·t)²; inactive axes contribute 0.
        cs, ss, c0 = 0.0, 0.0, 0.0
        c_list = np.zeros(3)
        s_list = np.zeros(3)
        for i in range(3):
            x = a[i] + mid * d[i]
            if x < lo[i]:
                c_list[i], s_list[i] = lo[i] - a[i], -d[i]
            elif x > hi[i]:
                c_list[i], s_list[i] = a[i] - hi[i], d[i]
        for i in range(3):
            cs += c_list[i] * s_list[i]
            ss += s_list[i] * s_list[i]
        t = t0 if ss == 0.0 else min(max(-cs / ss, t0), t1)
        for i in range(3):
            e = c_list[i] + s_list[i] * t
            c0 += e * e
        best = min(best, c0)
    return best


@njit(cache=True)
def _point_segment_distance2(p, a, d):
    """Squared distance from point ``p`` to segment ``a + t·d``, ``t ∈ [0, 1]``."""
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    t = 0.0
    if dd > 0.0:
        t = ((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1] + (p[2] - a[2]) * d[2]) / dd
        t = min(max(t, 0.0), 1.0)
    s = 0.0
    for i in range(3):
        e = p[i] - a[i] - t * d[i]
        s += e * e
    return s


@njit(cache=True)
def _index_range(lo_m, hi_m, size, voxel_m, reach_m):
    """Voxel coordinate ranges ``[i0, i1]`` (inclusive) covering the interval box
    ``[lo_m, hi_m]``, clipped to the grid; ``i0 > i1`` on an axis when it misses the grid."""
    i0 = np.empty(3, dtype=np.int64)
    i1 = np.empty(3, dtype=np.int64)
    for i in range(3):
        i0[i] = max(int(np.floor((lo_m[i] + reach_m) / voxel_m)), 0)
        i1[i] = min(int(np.floor((hi_m[i] + reach_m) / voxel_m)), size - 1)
    return i0, i1


@njit(cache=True)
def mark_capsule(mask, a, b, radius, size, voxel_m, reach_m):
    """Mark in ``mask`` ``(G³,)`` every voxel touched by the capsule ``a..b`` (m) of ``radius``."""
    d = b - a
    i0, i1 = _index_range(np.minimum(a, b) - radius, np.maximum(a, b) + radius, size, voxel_m, reach_m)
    half = 0.5 * voxel_m
    sure2 = (radius + half) ** 2  # the cube contains the ball of radius h/2 round its centre
    maybe2 = (radius + half * np.sqrt(3.0) + 1e-12) ** 2  # ... and lies in the ball of radius h·√3/2
    r2 = radius * radius + 1e-15
    c = np.empty(3)
    for z in range(i0[2], i1[2] + 1):
        c[2] = (z + 0.5) * voxel_m - reach_m
        for y in range(i0[1], i1[1] + 1):
            c[1] = (y + 0.5) * voxel_m - reach_m
            row = size * (y + size * z)
            for x in range(i0[0], i1[0] + 1):
                if mask[row + x]:
                    continue
                c[0] = (x + 0.5) * voxel_m - reach_m
                dist2 = _point_segment_distance2(c, a, d)
                if dist2 <= sure2 or (dist2 <= maybe2 and segment_cube_distance2(a, d, c - half, c + half) <= r2):
                    mask[row + x] = True


@njit(cache=True)
def _separated(t, axis, rot, half_box, half_voxel):
    """Whether ``axis`` separates a box (centre offset ``t`` from the voxel centre, axes the
    columns of ``rot``, half extents ``half_box``) from a voxel cube of half side ``half_voxel``."""
    norm = np.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    if norm < 1e-9:  # a degenerate axis separates nothing; skipping it stays conservative
        return False
    box = 0.0
    for k in range(3):
        box += half_box[k] * abs(rot[0, k] * axis[0] + rot[1, k] * axis[1] + rot[2, k] * axis[2])
    cube = half_voxel * (abs(axis[0]) + abs(axis[1]) + abs(axis[2]))
    return abs(t[0] * axis[0] + t[1] * axis[1] + t[2] * axis[2]) > box + cube + 1e-12 * norm


@njit(cache=True)
def mark_box(mask, pose, half_box, size, voxel_m, reach_m):
    """Mark in ``mask`` ``(G³,)`` every voxel touched by the oriented box ``pose`` ``(4, 4)``
    with half extents ``half_box`` ``(3,)`` m (separating-axis test, 15 axes)."""
    rot = pose[:3, :3]
    centre = pose[:3, 3]
    extent = np.zeros(3)
    for i in range(3):
        for k in range(3):
            extent[i] += abs(rot[i, k]) * half_box[k]
    i0, i1 = _index_range(centre - extent, centre + extent, size, voxel_m, reach_m)
    half = 0.5 * voxel_m
    c = np.empty(3)
    axis = np.empty(3)
    for z in range(i0[2], i1[2] + 1):
        c[2] = (z + 0.5) * voxel_m - reach_m
        for y in range(i0[1], i1[1] + 1):
            c[1] = (y + 0.5) * voxel_m - reach_m
            row = size * (y + size * z)
            for x in range(i0[0], i1[0] + 1):
                if mask[row + x]:
                    continue
                c[0] = (x + 0.5) * voxel_m - reach_m
                t = centre - c
                hit = True
                for k in range(3):  # the box's own axes (the grid axes are the index range)
                    if _separated(t, rot[:, k], rot, half_box, half):
                        hit = False
                        break
                if hit:
                    for i in range(3):
                        for k in range(3):
                            axis[:] = 0.0
                            # grid axis i × box axis k
                            axis[(i + 1) % 3] = rot[(i + 2) % 3, k]
                            axis[(i + 2) % 3] = -rot[(i + 1) % 3, k]
                            if _separated(t, axis, rot, half_box, half):
                                hit = False
                                break
                        if not hit:
                            break
                if hit:
                    mask[row + x] = True


@njit(parallel=True, cache=True)
def swept_masks(sample_ptr, segments, radius, box_poses, box_half, inflate, size, voxel_m, reach_m, masks):
    """Fill ``masks[m]`` with the voxels the robot touches at the samples of motion ``m``.

    Parameters
    ----------
    sample_ptr : int64, shape (M + 1,)
        Samples of motion ``m`` are ``sample_ptr[m]:sample_ptr[m+1]``.
    segments : float64, shape (S, C, 2, 3)
        Capsule end points per sample, m.
    radius : float64, shape (C,)
        Capsule radii, m.
    box_poses : float64, shape (S, B, 4, 4)
        Box poses per sample.
    box_half : float64, shape (B, 3)
        Box half extents, m.
    inflate : float64, shape (M,)
        Margin added to every shape of motion ``m``, m: the farthest any point of the robot
        gets from where it is at the nearest sample.
    masks : bool, shape (M, G³)
        Output, all False on entry.
    """
    for m in prange(len(sample_ptr) - 1):
        mask = masks[m]
        for s in range(sample_ptr[m], sample_ptr[m + 1]):
            for c in range(radius.shape[0]):
                mark_capsule(
                    mask, segments[s, c, 0], segments[s, c, 1], radius[c] + inflate[m], size, voxel_m, reach_m
                )
            for b in range(box_half.shape[0]):
                mark_box(mask, box_poses[s, b], box_half[b] + inflate[m], size, voxel_m, reach_m)


@njit(cache=True)
def mark_convex(mask, pose, vertices, normals, offsets, inflate, size, voxel_m, reach_m):
    """Mark in ``mask`` ``(G³,)`` every voxel within ``inflate`` m of the convex solid with hull
    ``vertices`` ``(V, 3)`` and half-spaces ``normals · x <= offsets`` (``(F, 3)``, ``(F,)``)
    in the frame ``pose`` ``(4, 4)``.

    A voxel is skipped only when separated from the solid grown by ``inflate``: by a grid
    axis (outside the world bounding box) or by a plane (every corner beyond
    ``offset + inflate``, valid because the planes' normals are unit and the solid lies in
    each half-space). Skipping the edge-edge axes of an exact separating-axis test leaves
    some voxels near edges marked; none that the solid touches is ever skipped.
    """
    rot = pose[:3, :3]
    t = pose[:3, 3]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for v in range(vertices.shape[0]):
        for i in range(3):
            w = rot[i, 0] * vertices[v, 0] + rot[i, 1] * vertices[v, 1] + rot[i, 2] * vertices[v, 2] + t[i]
            lo[i] = min(lo[i], w)
            hi[i] = max(hi[i], w)
    i0, i1 = _index_range(lo - inflate, hi + inflate, size, voxel_m, reach_m)
    n_planes = normals.shape[0]
    world = np.empty((n_planes, 3))
    limit = np.empty(n_planes)
    half = 0.5 * voxel_m
    for f in range(n_planes):
        spread = 0.0
        shift = 0.0
        for i in range(3):
            w = rot[i, 0] * normals[f, 0] + rot[i, 1] * normals[f, 1] + rot[i, 2] * normals[f, 2]
            world[f, i] = w
            spread += abs(w)
            shift += w * t[i]
        # The voxel's nearest corner is at n·c − h/2·|n|₁; it is separated beyond this.
        limit[f] = offsets[f] + shift + inflate + half * spread + 1e-12
    for z in range(i0[2], i1[2] + 1):
        cz = (z + 0.5) * voxel_m - reach_m
        for y in range(i0[1], i1[1] + 1):
            cy = (y + 0.5) * voxel_m - reach_m
            row = size * (y + size * z)
            for x in range(i0[0], i1[0] + 1):
                if mask[row + x]:
                    continue
                cx = (x + 0.5) * voxel_m - reach_m
                hit = True
                for f in range(n_planes):
                    if world[f, 0] * cx + world[f, 1] * cy + world[f, 2] * cz > limit[f]:
                        hit = False
                        break
                if hit:
                    mask[row + x] = True


@njit(parallel=True, cache=True)
def swept_convex_masks(sample_ptr, poses, vertex_ptr, vertices, plane_ptr, normals, offsets, inflate, size, voxel_m,
                       reach_m, masks):
    """Add to ``masks[m]`` the voxels the convex solids touch at the samples of motion ``m``.

    ``poses`` float64 ``(S, K, 4, 4)``: each solid's link frame per sample; solid ``k`` has
    vertices ``vertices[vertex_ptr[k]:vertex_ptr[k+1]]`` and planes
    ``plane_ptr[k]:plane_ptr[k+1]`` of ``normals``/``offsets`` (link frame). Other
    arguments as :func:`swept_masks`.
    """
    for m in prange(len(sample_ptr) - 1):
        mask = masks[m]
        for s in range(sample_ptr[m], sample_ptr[m + 1]):
            for k in range(vertex_ptr.shape[0] - 1):
                mark_convex(
                    mask, poses[s, k], vertices[vertex_ptr[k] : vertex_ptr[k + 1]],
                    normals[plane_ptr[k] : plane_ptr[k + 1]], offsets[plane_ptr[k] : plane_ptr[k + 1]],
                    inflate[m], size, voxel_m, reach_m,
                )


@njit(cache=True)
def union_of_cuboids(group_ptr, lo, hi, size, capacity):
    """Union of axis-aligned voxel cuboids per group, as CSR of ascending voxel indices.

    Parameters
    ----------
    group_ptr : int64, shape (E + 1,)
        Cuboids of group ``e`` are ``group_ptr[e]:group_ptr[e+1]``.
    lo, hi : int64, shape (N, 3)
        Inclusive voxel coordinate ranges of each cuboid (inside the grid).
    capacity : int
        Upper bound on the output size (the sum of cuboid volumes).

    Returns
    -------
    indptr : int64, shape (E + 1,)
    voxels : int32, shape (indptr[-1],)
    """
    mask = np.zeros(size**3, dtype=np.bool_)
    out = np.empty(capacity, dtype=np.int32)
    indptr = np.zeros(len(group_ptr), dtype=np.int64)
    n = 0
    for e in range(len(group_ptr) - 1):
        start = n
        for k in range(group_ptr[e], group_ptr[e + 1]):
            for z in range(lo[k, 2], hi[k, 2] + 1):
                for y in range(lo[k, 1], hi[k, 1] + 1):
                    row = size * (y + size * z)
                    for x in range(lo[k, 0], hi[k, 0] + 1):
                        if not mask[row + x]:
                            mask[row + x] = True
                            out[n] = row + x
                            n += 1
        out[start:n] = np.sort(out[start:n])
        for i in range(start, n):
            mask[out[i]] = False
        indptr[e + 1] = n
    return indptr, out[:n].copy()
