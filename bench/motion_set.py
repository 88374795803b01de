"""Paper-scale motion sets (16,384 poses, 32,768 motions, G = 32) for every robot.

Prints wall time, peak memory, voxels per motion and how much the conservative
voxelization over-approximates the robot's true swept volume (Monte Carlo: points drawn
uniformly in a motion's swept voxels, kept when some densely interpolated
configuration's geometry contains them). Each robot runs in a fresh process so its peak
RSS is its own.
"""

from __future__ import annotations

import multiprocessing
import resource
import time

import numpy as np

POSES, MOTIONS, GRID, SEED = 16384, 32768, 32, 1
MC_MOTIONS, MC_POINTS, MC_REFINE = 100, 4000, 4


def inside_robot(robot, configs: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether each point ``(N, 3)`` lies in the geometry at any of ``configs`` ``(K, dof)``."""
    frames = robot.fk(configs)
    seg = robot.capsule_segments(frames)  # (K, C, 2, 3)
    a, d = seg[:, :, 0], seg[:, :, 1] - seg[:, :, 0]
    rel = points[:, None, None, :] - a[None]  # (N, K, C, 3)
    t = np.clip(np.sum(rel * d, -1) / np.maximum(np.sum(d * d, -1), 1e-300), 0, 1)
    dist2 = np.sum((rel - t[..., None] * d) ** 2, -1)
    hit = np.any(dist2 <= robot.capsules.radius**2, axis=(1, 2))
    boxes = robot.box_poses(frames)  # (K, B, 4, 4)
    local = np.einsum("kbji,nkbj->nkbi", boxes[..., :3, :3], points[:, None, None, :] - boxes[None, ..., :3, 3])
    hit |= np.any(np.all(np.abs(local) <= robot.boxes.half, axis=-1), axis=(1, 2))
    poses = robot.convex_poses(frames)  # (K, S, 4, 4)
    for k, (normals, offsets, centre, radius) in enumerate(exact_hulls(robot)):  # meshes, cylinders
        pose = poses[:, k]
        # Only points inside the hull's bounding ball at some configuration need the planes.
        ball = pose[:, :3, :3] @ centre + pose[:, :3, 3]  # (K, 3)
        n, c = np.nonzero(np.linalg.norm(points[:, None, :] - ball[None], axis=-1) <= radius)
        n, c = n[~hit[n]], c[~hit[n]]
        local = np.einsum("mji,mj->mi", pose[c, :3, :3], points[n] - pose[c, :3, 3])
        hit[n[np.all(local @ normals.T <= offsets, axis=-1)]] = True
    return hit


_HULLS: dict[str, list] = {}


def exact_hulls(robot) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """Every facet plane of each convex solid's hull (the voxelizer keeps at most MAX_PLANES),
    and a ball around the hull: ``(normals, offsets, centre, radius)``."""
    from cefsim.robots.convex import hull_planes

    if robot.name not in _HULLS:
        c = robot.convexes
        hulls = []
        for k in range(len(c)):
            vertices, normals, offsets = hull_planes(c.vertices[c.vertex_ptr[k]:c.vertex_ptr[k + 1]], 10**6)
            centre = vertices.mean(axis=0)
            hulls.append((normals, offsets, centre, np.linalg.norm(vertices - centre, axis=1).max()))
        _HULLS[robot.name] = hulls
    return _HULLS[robot.name]


def volume_ratio(ms, robot, rng) -> float:
    """Swept-voxel volume / Monte Carlo estimate of the robot's swept volume."""
    from cefsim.grid import Grid
    from cefsim.motion_set import sample_counts

    grid = Grid(ms.grid, ms.reach_m)
    voxel_volume, true_volume = 0.0, 0.0
    for m in rng.choice(ms.n_motions, MC_MOTIONS, replace=False):
        swept = ms.swept(m)
        q0, q1 = ms.poses[ms.edges[m]]
        steps, _ = sample_counts(robot, q0[None], q1[None], grid.voxel_m)
        t = np.linspace(0, 1, MC_REFINE * int(steps[0]) + 1)[:, None]
        points = grid.centres_m(rng.choice(swept, MC_POINTS)) + rng.uniform(-0.5, 0.5, (MC_POINTS, 3)) * grid.voxel_m
        inside = np.zeros(MC_POINTS, dtype=bool)
        for chunk in np.array_split(np.arange(len(t)), max(1, len(t) // 16)):
            inside |= inside_robot(robot, q0 + t[chunk] * (q1 - q0), points)
        volume = len(swept) * grid.voxel_m**3
        voxel_volume += volume
        true_volume += volume * inside.mean()
    return voxel_volume / true_volume


def run(name: str) -> dict:
    from cefsim.motion_set import generate_motion_set
    from cefsim.robots import load_robot

    start, cpu = time.perf_counter(), time.process_time()
    ms = generate_motion_set(name, POSES, MOTIONS, GRID, SEED)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB → GiB
    counts = np.diff(ms.swept_indptr)
    ratio = volume_ratio(ms, load_robot(name), np.random.default_rng(0))
    return dict(robot=name, wall=wall, cpu=cpu, peak=peak, mean=counts.mean(), max=counts.max(), reach=ms.reach_m, ratio=ratio)


def main() -> None:
    import os
    import sys

    from cefsim.robots import ROBOTS

    names = sys.argv[1:] or ROBOTS
    print(f"load average {os.getloadavg()} (2 cores shared with other jobs)")
    print(f"motion sets: {POSES} poses, {MOTIONS} motions, G={GRID}, seed {SEED}")
    print(f"{'robot':10} {'reach m':>8} {'wall s':>7} {'cpu s':>7} {'peak GiB':>9} {'mean vox':>9} {'max vox':>8} {'vox/true vol':>13}")
    context = multiprocessing.get_context("spawn")
    for name in names:
        with context.Pool(1) as pool:
            r = pool.apply(run, (name,))
        print(
            f"{r['robot']:10} {r['reach']:8.3f} {r['wall']:7.1f} {r['cpu']:7.1f} {r['peak']:9.2f} "
            f"{r['mean']:9.1f} {r['max']:8d} {r['ratio']:13.2f}"
        )


if __name__ == "__main__":
    main()
