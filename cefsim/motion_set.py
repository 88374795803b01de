"""Motion sets (SPEC §2): collision-free poses, edges between nearby poses, swept spaces.

Poses are sampled uniformly within the joint limits and kept when pybullet finds no
self-collision. Edges follow Leven & Hutchinson's roadmap: each pose is joined to its
k nearest neighbours in C-space (Euclidean in joint angles, rad); of those pairs the
``n_motions`` shortest unique ones are kept, ties broken by pose indices. A motion is the
straight C-space segment ``poses[i] → poses[j]`` (``i < j``); its swept space is
voxelized conservatively (SPEC §1, :func:`swept_spaces`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .archive import NpzArchive, NpzRecord, array
from .errors import require
from .grid import Grid, check_grid
from .robots import Robot, load_robot
from .robots.bullet import self_colliding
from .voxelize import swept_convex_masks, swept_masks

Progress = Callable[[int, int], None] | None

# SeedSequence stream label of pose sampling (a constant, so seeds never collide with
# other streams drawn from the same user seed).
POSE_STREAM = 0x9E05
POSE_BATCH = 1024
# Candidates drawn without finding one free pose before the robot is refused.
MAX_BLIND_DRAWS = 8 * POSE_BATCH
# At most this many draws per pose asked for (beyond the blind draws): a robot free in
# fewer than 1 of 256 configurations is refused instead of sampled for hours.
MAX_DRAWS_PER_POSE = 256
# Motions voxelized at once (one dense bool mask each); fewer on grids where that would
# exceed MASK_BLOCK voxels (32 MiB). Speed hardly depends on it (64 to 1024 within 10 %).
SWEEP_BLOCK = 64
MASK_BLOCK = 1 << 25


@dataclass(frozen=True, eq=False)
class MotionSet(NpzArchive):
    """A motion set with its swept spaces; fields are the SPEC §11 ``motion_set.npz`` keys.

    Attributes
    ----------
    robot : str
    grid : int
        ``G``.
    reach_m : float
        Half the side of the environment cube, m.
    poses : float64, shape (P, dof)
        Joint angles, rad.
    edges : int32, shape (M, 2)
        Pose indices ``(i, j)``, ``i < j``, of each motion.
    swept_indptr : int64, shape (M + 1,)
    swept_voxels : int32
        Linear voxel indices, ascending within each motion.
    joints : tuple of str, length dof
        URDF names of the joints whose values the pose columns hold (SPEC §16); empty
        when read from an archive written before the key existed.
    """

    robot: str
    grid: int
    reach_m: float
    poses: np.ndarray
    edges: np.ndarray
    swept_indptr: np.ndarray
    swept_voxels: np.ndarray
    joints: tuple[str, ...] = ()

    @property
    def n_motions(self) -> int:
        return int(self.edges.shape[0])

    def swept(self, m: int) -> np.ndarray:
        """Swept space of motion ``m``: ascending int32 voxel indices."""
        return self.swept_voxels[self.swept_indptr[m] : self.swept_indptr[m + 1]]

    def write(self, target) -> None:
        """Write :meth:`to_bytes`'s archive into the binary file ``target``, array by array
        (the archive is never held whole in memory)."""
        np.savez(
            target,
            poses=self.poses.astype(np.float64),
            edges=self.edges.astype(np.int32),
            swept_indptr=self.swept_indptr.astype(np.int64),
            swept_voxels=self.swept_voxels.astype(np.int32),
            grid=np.int64(self.grid),
            reach_m=np.float64(self.reach_m),
            robot=np.str_(self.robot),
            joints=np.array(self.joints, dtype=np.str_),
        )

    @classmethod
    def load(cls, path) -> MotionSet:
        """Read a ``motion_set.npz`` from a path or binary file, array by array."""
        with np.load(path, allow_pickle=False) as z:
            return cls(
                robot=str(z["robot"]),
                grid=int(z["grid"]),
                reach_m=float(z["reach_m"]),
                poses=z["poses"],
                edges=z["edges"],
                swept_indptr=z["swept_indptr"],
                swept_voxels=z["swept_voxels"],
                joints=_joints(z),
            )


def _joints(archive) -> tuple[str, ...]:
    return tuple(str(name) for name in archive["joints"]) if "joints" in archive.files else ()


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_parameters(robot: str, n_poses: int, n_motions: int, grid: int, seed: int) -> Robot:
    """Validate motion-set parameters; return the robot. Raises ``ParameterError``."""
    model = load_robot(robot)
    require(_is_int(n_poses) and n_poses >= 2, "n_poses", f"{n_poses!r} poses", "an integer >= 2")
    pairs = n_poses * (n_poses - 1) // 2
    require(
        _is_int(n_motions) and 1 <= n_motions <= pairs,
        "n_motions",
        f"{n_motions!r} motions between {n_poses} poses",
        f"an integer from 1 to n_poses·(n_poses−1)/2 = {pairs}",
    )
    check_grid(grid)
    require(_is_int(seed) and seed >= 0, "seed", f"{seed!r} is not a non-negative integer", "an integer >= 0")
    return model


def sample_poses(robot: Robot, n_poses: int, seed: int, progress: Progress = None) -> np.ndarray:
    """``n_poses`` configurations uniform within the joint limits, without self-collision.

    Candidates are drawn in fixed batches from one seeded stream and kept in draw order,
    so the result depends on ``(robot, n_poses, seed)`` only. Returns ``(n_poses, dof)`` rad.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, POSE_STREAM]))
    low, high = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    kept: list[np.ndarray] = []
    count = drawn = 0
    budget = MAX_BLIND_DRAWS + MAX_DRAWS_PER_POSE * n_poses  # every loop here is bounded
    while count < n_poses:
        batch = low + (high - low) * rng.random((POSE_BATCH, robot.dof))
        free = batch[~self_colliding(robot, batch)][: n_poses - count]
        drawn += POSE_BATCH
        require(count + len(free) > 0 or drawn < MAX_BLIND_DRAWS, "robot",
                f"{robot.name} self-collides in all {drawn} configurations drawn within its joint limits",
                "a robot with collision-free configurations")
        require(count + len(free) >= n_poses or drawn < budget, "robot",
                f"{robot.name}: only {count + len(free)} of {n_poses} poses free of self-collision "
                f"in {drawn} configurations drawn within its joint limits",
                f"a robot free of self-collision in at least 1 of {MAX_DRAWS_PER_POSE} configurations")
        kept.append(free)
        count += len(free)
        if progress:
            progress(count, n_poses)
    return np.concatenate(kept)


def select_edges(poses: np.ndarray, n_motions: int) -> np.ndarray:
    """The ``n_motions`` shortest unique edges of the k-nearest-neighbour graph of ``poses``.

    ``k`` starts at about ``2·n_motions / P`` and doubles until the graph has enough
    unique edges. Edges are sorted by (C-space length, i, j) and returned as int32
    ``(n_motions, 2)`` with ``i < j``.
    """
    n = len(poses)
    tree = cKDTree(poses)
    k = min(n - 1, 2 * n_motions // n + 2)
    while True:
        _, neighbours = tree.query(poses, k=k + 1)
        i = np.repeat(np.arange(n), k)
        j = neighbours[:, 1:].ravel()
        keys = np.unique(np.minimum(i, j).astype(np.int64) * n + np.maximum(i, j))
        keys = keys[keys // n != keys % n]  # a pose listed as its own neighbour (duplicates)
        if len(keys) >= n_motions or k == n - 1:
            break
        k = min(n - 1, 2 * k)
    a, b = keys // n, keys % n
    length = np.linalg.norm(poses[b] - poses[a], axis=1)
    order = np.lexsort((b, a, length))[:n_motions]
    return np.stack([a[order], b[order]], axis=1).astype(np.int32)


def sample_counts(robot: Robot, q0: np.ndarray, q1: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Interpolation steps and shape inflation per motion.

    No point of the robot moves more than ``travel = Σ_j |Δq_j|·distal_radius_j`` along
    a motion. With ``n = ceil(travel / (h/2))`` equal steps no point moves more than half a
    voxel between samples (SPEC §1), and every configuration is within ``travel / (2n)``
    (≤ h/4) of a sample: inflating every shape by that margin makes the union of the
    sampled shapes cover the continuous sweep.

    Returns ``steps`` int64 ``(M,)`` (≥ 1) and ``inflate`` float64 ``(M,)`` m.
    """
    travel = np.abs(q1 - q0) @ robot.distal_radius()
    steps = np.maximum(1, np.ceil(travel / (0.5 * voxel_m))).astype(np.int64)
    return steps, travel / (2.0 * steps)


def _sweep_block(robot: Robot, q0: np.ndarray, q1: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Swept spaces of the motions ``q0[m] → q1[m]``: per-motion counts and the flat
    ascending voxels (row-major ``nonzero`` keeps each motion's voxels sorted)."""
    steps, inflate = sample_counts(robot, q0, q1, grid.voxel_m)
    sample_ptr = np.concatenate([[0], np.cumsum(steps + 1)])
    motion = np.repeat(np.arange(len(steps)), steps + 1)
    t = (np.arange(sample_ptr[-1]) - sample_ptr[motion]) / steps[motion]
    configs = q0[motion] + t[:, None] * (q1 - q0)[motion]
    frames = robot.fk(configs)
    masks = np.zeros((len(steps), grid.n_voxels), dtype=bool)
    swept_masks(
        sample_ptr,
        np.ascontiguousarray(robot.capsule_segments(frames)),
        robot.capsules.radius,
        np.ascontiguousarray(robot.box_poses(frames)),
        robot.boxes.half,
        inflate,
        grid.size,
        grid.voxel_m,
        grid.reach_m,
        masks,
    )
    c = robot.convexes
    if len(c):
        swept_convex_masks(sample_ptr, np.ascontiguousarray(robot.convex_poses(frames)), c.vertex_ptr, c.vertices,
                           c.plane_ptr, c.normals, c.offsets, inflate, grid.size, grid.voxel_m, grid.reach_m, masks)
    rows, cols = np.nonzero(masks)
    return np.bincount(rows, minlength=len(steps)), cols.astype(np.int32)


def sweep_block(grid: int) -> int:
    """Motions voxelized per dense mask block at grid ``G``. Blocks start at multiples of
    it, so any block-aligned split of the motions computes exactly the same blocks."""
    check_grid(grid)
    return max(1, min(SWEEP_BLOCK, MASK_BLOCK // grid**3))


def swept_spaces(
    robot: Robot, poses: np.ndarray, edges: np.ndarray, grid: Grid, progress: Progress = None
) -> tuple[np.ndarray, np.ndarray]:
    """Conservative swept space of every edge as CSR ``(indptr int64 (M+1,), voxels int32)``."""
    counts, voxels = _sweep_range(robot, poses, edges, grid, 0, len(edges), progress)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), voxels


def _sweep_range(
    robot: Robot, poses: np.ndarray, edges: np.ndarray, grid: Grid, start: int, stop: int, progress: Progress = None
) -> tuple[np.ndarray, np.ndarray]:
    """Swept spaces of edges ``[start, stop)``: per-motion voxel counts int64 and the
    voxels int32, block by block (``start`` a multiple of :func:`sweep_block`)."""
    block = sweep_block(grid.size)
    require(start % block == 0 and 0 <= start <= stop <= len(edges), "start",
            f"[{start}, {stop}) is not a block-aligned range of {len(edges)} motions", f"multiples of {block}")
    counts, voxels = [np.zeros(0, np.int64)], [np.zeros(0, np.int32)]
    for lo in range(start, stop, block):
        e = edges[lo : min(stop, lo + block)]
        c, v = _sweep_block(robot, poses[e[:, 0]], poses[e[:, 1]], grid)
        counts.append(c)
        voxels.append(v)
        if progress:
            progress(lo + len(e) - start, stop - start)
    return np.concatenate(counts).astype(np.int64), np.concatenate(voxels).astype(np.int32)


@dataclass(frozen=True, eq=False)
class Roadmap(NpzRecord):
    """A motion set before its swept spaces: the poses and edges (cheap), from which the
    swept spaces are computed by motion range (the costly part, sharded by the service).

    Attributes as :class:`MotionSet` (``poses`` float64 (P, dof) rad, ``edges`` int32 (M, 2)).
    """

    robot: str
    grid: int
    reach_m: float
    poses: np.ndarray = array(np.float64, 2)
    edges: np.ndarray = array(np.int32, 2)
    joints: tuple[str, ...] = ()

    @property
    def n_motions(self) -> int:
        return int(self.edges.shape[0])


@dataclass(frozen=True, eq=False)
class SweptPart(NpzRecord):
    """Swept spaces of motions ``[start, stop)`` of a roadmap: ``counts`` int64
    (stop − start,) voxels per motion, ``voxels`` int32 ascending within each motion."""

    start: int
    stop: int
    counts: np.ndarray = array(np.int64)
    voxels: np.ndarray = array(np.int32)


def generate_roadmap(robot: str, n_poses: int, n_motions: int, grid: int, seed: int, progress: Progress = None) -> Roadmap:
    """Poses and edges of the motion set :func:`generate_motion_set` makes from the same arguments."""
    model = check_parameters(robot, n_poses, n_motions, grid, seed)
    poses = sample_poses(model, n_poses, seed, progress)
    return Roadmap(robot, grid, model.reach_m, poses, select_edges(poses, n_motions), model.joint_names)


def sweep_ranges(n_motions: int, grid: int, n_shards: int) -> list[tuple[int, int]]:
    """Split ``range(n_motions)`` into at most ``n_shards`` near-equal block-aligned ranges."""
    block = sweep_block(grid)
    n_blocks = -(-n_motions // block)
    n_shards = max(1, min(int(n_shards), n_blocks))
    bounds = [min(n_motions, block * (i * n_blocks // n_shards)) for i in range(n_shards + 1)]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def sweep_roadmap(roadmap: Roadmap, start: int, stop: int, progress: Progress = None) -> SweptPart:
    """Swept spaces of motions ``[start, stop)`` (``start`` block-aligned, see :func:`sweep_ranges`)."""
    counts, voxels = _sweep_range(
        load_robot(roadmap.robot), roadmap.poses, roadmap.edges, Grid(roadmap.grid, roadmap.reach_m), start, stop, progress
    )
    return SweptPart(start, stop, counts, voxels)


def assemble_motion_set(roadmap: Roadmap, parts: list[SweptPart]) -> MotionSet:
    """The motion set from its roadmap and swept parts covering every motion, in order."""
    require([(p.start, p.stop) for p in parts] == list(zip([0] + [p.stop for p in parts[:-1]], [p.stop for p in parts]))
            and parts and parts[-1].stop == roadmap.n_motions, "parts",
            "swept parts do not cover the motions in order", f"consecutive ranges from 0 to {roadmap.n_motions}")
    counts = np.concatenate([p.counts for p in parts])
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    voxels = np.concatenate([p.voxels for p in parts]).astype(np.int32)
    return MotionSet(roadmap.robot, roadmap.grid, roadmap.reach_m, roadmap.poses, roadmap.edges, indptr, voxels,
                     roadmap.joints)


def generate_motion_set(
    robot: str, n_poses: int, n_motions: int, grid: int, seed: int, progress: Progress = None
) -> MotionSet:
    """Generate a motion set (SPEC §2); same arguments give the same arrays, bit for bit.

    ``progress(done, total)`` counts poses then motions (``total = n_poses + n_motions``).
    """
    total = n_poses + n_motions
    report_poses = (lambda done, _: progress(done, total)) if progress else None
    report_motions = (lambda done, _: progress(n_poses + done, total)) if progress else None
    roadmap = generate_roadmap(robot, n_poses, n_motions, grid, seed, report_poses)
    return assemble_motion_set(roadmap, [sweep_roadmap(roadmap, 0, roadmap.n_motions, report_motions)])
