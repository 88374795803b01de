"""Obstacle environments (SPEC §3): sets of random axis-aligned cuboids, voxelized.

Defaults (paper §5.1, decisions documented here):

- Obstacle sides are uniform in 5–20 cm for the Jaco2 and scale with the robot's reach
  (``sides × reach_m / reach_m(jaco2)``), so obstacles are the same size relative to the
  grid for every robot and a density means the same thing for all of them.
- Centres are uniform in the environment cube; each cuboid is voxelized conservatively
  (every voxel the closed cuboid touches) and clipped to the grid.
- No obstacle voxel lies in the bounding box of the base link's (conservative) voxels;
  such obstacles are rejected and the next draw is used.
- The paper's "3–12 obstacles" cannot give 1–4 % occupancy on a 32³ grid (it gives
  about 0.5 %), so the count follows the target instead: environment ``e`` has
  ``max(1, floor(n̄·(0.4 + 1.2·u_e) + v_e))`` obstacles (``u, v`` uniform), the paper's
  3–12 spread around its mean of 7.5, scaled to a mean ``n̄``. ``n̄`` is calibrated
  deterministically until the achieved mean occupancy is within 1 % of the target.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .archive import NpzArchive
from .errors import ParameterError, require
from .spec import DENSITY_PRESETS
from .grid import Grid, check_grid
from .robots import Robot, load_robot
from .voxelize import mark_box, mark_capsule, mark_convex, union_of_cuboids

Progress = Callable[[int, int], None] | None

PAPER_SIDES_M = (0.05, 0.20)  # for the Jaco2
SIDE_REFERENCE_ROBOT = "jaco2"
COUNT_SPREAD = (0.4, 1.6)  # the paper's 3..12 obstacles relative to their mean 7.5
MAX_MEAN_OBSTACLES = 500  # bounds environment size; sets the top of the reachable range
CALIBRATION_TOLERANCE = 0.01
CALIBRATION_ROUNDS = 12
PILOT_ENVIRONMENTS = 2048
OBSTACLE_BATCH = 1 << 16
# Every generation loop is bounded: an obstacle stream draws at most
# MIN_DRAW_BATCHES + MAX_DRAWS_PER_OBSTACLE · ceil(n / OBSTACLE_BATCH) batches for n
# obstacles (so at least 1 candidate in MAX_DRAWS_PER_OBSTACLE must clear the base).
MIN_DRAW_BATCHES = 8
MAX_DRAWS_PER_OBSTACLE = 64
PILOT_OBSTACLES = 4096
# SeedSequence stream labels.
COUNT_STREAM, OBSTACLE_STREAM, PILOT_STREAM = 0xC0, 0x0B, 0x91


@dataclass(frozen=True, eq=False)
class EnvironmentSet(NpzArchive):
    """Environments of one density; the SPEC §11 ``environments-<density>.npz`` keys plus metadata.

    Attributes
    ----------
    robot : str
    grid : int
    label : str
        ``"D1"``..``"D4"`` or the custom percent as given (e.g. ``"2.5"``).
    target_percent : float
    density_percent : float
        Achieved mean voxel occupancy, percent of ``G³``.
    seed : int
    obstacle_indptr : int64, shape (E + 1,)
    obstacle_voxels : int32
        Ascending within each environment.
    """

    robot: str
    grid: int
    label: str
    target_percent: float
    density_percent: float
    seed: int
    obstacle_indptr: np.ndarray
    obstacle_voxels: np.ndarray

    @property
    def n_environments(self) -> int:
        return int(self.obstacle_indptr.shape[0] - 1)

    def obstacles(self, e: int) -> np.ndarray:
        """Obstacle voxels of environment ``e``: ascending int32 indices."""
        return self.obstacle_voxels[self.obstacle_indptr[e] : self.obstacle_indptr[e + 1]]

    def write(self, target) -> None:
        """Write :meth:`to_bytes`'s archive into the binary file ``target``, array by array."""
        np.savez(
            target,
            obstacle_indptr=self.obstacle_indptr.astype(np.int64),
            obstacle_voxels=self.obstacle_voxels.astype(np.int32),
            density_percent=np.float64(self.density_percent),
            robot=np.str_(self.robot),
            grid=np.int64(self.grid),
            label=np.str_(self.label),
            target_percent=np.float64(self.target_percent),
            seed=np.int64(self.seed),
        )

    @classmethod
    def load(cls, path) -> EnvironmentSet:
        """Read an ``environments-<density>.npz`` from a path or binary file, array by array."""
        with np.load(path, allow_pickle=False) as z:
            return cls(
                robot=str(z["robot"]),
                grid=int(z["grid"]),
                label=str(z["label"]),
                target_percent=float(z["target_percent"]),
                density_percent=float(z["density_percent"]),
                seed=int(z["seed"]),
                obstacle_indptr=z["obstacle_indptr"],
                obstacle_voxels=z["obstacle_voxels"],
            )


def parse_density(density: str | float) -> tuple[str, float]:
    """``"D1"``..``"D4"``, a number or a numeric string → ``(label, target percent)``."""
    if isinstance(density, str) and density in DENSITY_PRESETS:
        return density, DENSITY_PRESETS[density]
    try:
        percent = float(density)
    except (TypeError, ValueError):
        percent = float("nan")
    require(
        np.isfinite(percent) and 0 < percent < 100 and not isinstance(density, bool),
        "density",
        f"{density!r} is neither a preset nor a percentage",
        f"{', '.join(DENSITY_PRESETS)} or a number of percent in (0, 100)",
    )
    return (density if isinstance(density, str) else f"{percent:g}"), percent


def obstacle_sides_m(robot: Robot) -> tuple[float, float]:
    """Range of obstacle sides for ``robot``, m: the paper's 5–20 cm scaled by reach."""
    scale = robot.reach_m / load_robot(SIDE_REFERENCE_ROBOT).reach_m
    return PAPER_SIDES_M[0] * scale, PAPER_SIDES_M[1] * scale


def base_keepout(robot: Robot, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Inclusive voxel coordinate box ``(lo (3,), hi (3,))`` around the base link's voxels."""
    mask = np.zeros(grid.n_voxels, dtype=bool)
    for c in np.flatnonzero(robot.capsules.link == 0):
        p0, p1, r = robot.capsules.p0[c], robot.capsules.p1[c], robot.capsules.radius[c]
        mark_capsule(mask, p0, p1, r, grid.size, grid.voxel_m, grid.reach_m)
    for b in np.flatnonzero(robot.boxes.link == 0):
        mark_box(mask, robot.boxes.pose[b], robot.boxes.half[b], grid.size, grid.voxel_m, grid.reach_m)
    c = robot.convexes
    for k in np.flatnonzero(c.link == 0):
        planes = slice(c.plane_ptr[k], c.plane_ptr[k + 1])
        mark_convex(mask, np.eye(4), c.vertices[c.vertex_ptr[k] : c.vertex_ptr[k + 1]], c.normals[planes],
                    c.offsets[planes], 0.0, grid.size, grid.voxel_m, grid.reach_m)
    if not mask.any():  # a base link without geometry: keep the voxel at the base origin free
        mask[grid.index(grid.voxel_of_points(np.zeros((1, 3))))] = True
    coords = grid.coords(np.flatnonzero(mask))
    return coords.min(axis=0), coords.max(axis=0)


def keepout_percent(keep_lo: np.ndarray, keep_hi: np.ndarray, grid: Grid) -> float:
    """Share of the grid, percent, that the base keep-out box fills (no obstacle voxel there)."""
    return float(100.0 * np.prod(keep_hi - keep_lo + 1) / grid.n_voxels)


class NoRoomForObstacles(ParameterError):
    """Too few candidate obstacles clear the robot's base within the draw budget."""


class ObstacleStream:
    """Seeded, endless sequence of admissible obstacles as inclusive voxel ranges.

    Candidates are drawn in fixed batches and filtered in order, so the first ``n``
    obstacles depend on the seed only, however many are asked for.
    """

    def __init__(self, robot: Robot, grid: Grid, seed: int, stream: int):
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, stream]))
        self._grid = grid
        self._robot = robot.name
        self._sides = obstacle_sides_m(robot)
        self._keep_lo, self._keep_hi = base_keepout(robot, grid)
        self._lo = np.empty((0, 3), dtype=np.int64)
        self._hi = np.empty((0, 3), dtype=np.int64)
        self._batches = 0

    def _draw(self) -> None:
        g = self._grid
        centre = self._rng.uniform(-g.reach_m, g.reach_m, (OBSTACLE_BATCH, 3))
        half = 0.5 * self._rng.uniform(*self._sides, (OBSTACLE_BATCH, 3))
        lo, hi = g.voxel_of_points(centre - half), g.voxel_of_points(centre + half)
        hits_base = np.all((lo <= self._keep_hi) & (hi >= self._keep_lo), axis=1)
        self._lo = np.concatenate([self._lo, lo[~hits_base]])
        self._hi = np.concatenate([self._hi, hi[~hits_base]])

    def first(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``n`` obstacles: ``lo, hi`` int64 ``(n, 3)`` voxel coordinates.
        Raises :class:`NoRoomForObstacles` after the draw budget (module constants)."""
        budget = MIN_DRAW_BATCHES + MAX_DRAWS_PER_OBSTACLE * -(-n // OBSTACLE_BATCH)
        while len(self._lo) < n:
            # Out of budget, or (after the first batches) on course to run out of it at
            # the yield so far: stop now rather than draw in vain.
            hopeless = self._batches >= MIN_DRAW_BATCHES and len(self._lo) * budget < n * self._batches
            if self._batches >= budget or hopeless:
                g = self._grid
                fill = keepout_percent(self._keep_lo, self._keep_hi, g)
                raise NoRoomForObstacles(
                    "robot",
                    f"{self._robot}: only {len(self._lo):,} of {n:,} obstacles clear the base in "
                    f"{self._batches * OBSTACLE_BATCH:,} draws; the base fills {fill:.0f} % of the {g.size}³ grid",
                    "a base link that leaves room for obstacles in the grid")
            self._draw()
            self._batches += 1
        return self._lo[:n], self._hi[:n]


def obstacle_counts(mean: float, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Obstacles per environment for mean ``n̄``: ``max(1, floor(n̄·(a + (b−a)·u) + v))``,
    ``u, v`` uniform ``(E,)``; increasing in ``n̄``, mean ``≈ n̄`` when ``n̄ ≥ 1``."""
    low, high = COUNT_SPREAD
    return np.maximum(1, np.floor(mean * (low + (high - low) * u) + v)).astype(np.int64)


def _build(stream: ObstacleStream, counts: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR ``(indptr, voxels)`` of environments with ``counts`` obstacles taken in order."""
    ptr = np.concatenate([[0], np.cumsum(counts)])
    lo, hi = stream.first(int(ptr[-1]))
    capacity = int(np.prod(hi - lo + 1, axis=1).sum())
    return union_of_cuboids(ptr, lo, hi, size, capacity)


def _percent(indptr: np.ndarray, size: int) -> float:
    return float(100.0 * np.diff(indptr).mean() / size**3)


def _mean_obstacle_voxels(robot: Robot, grid: Grid, seed: int) -> float:
    """Mean voxels of one obstacle, from a fixed pilot of 4096 obstacles."""
    lo, hi = ObstacleStream(robot, grid, seed, PILOT_STREAM).first(PILOT_OBSTACLES)
    return float(np.prod(hi - lo + 1, axis=1).mean())


def density_facts(model: Robot, grid: int) -> dict:
    """What decides the densities ``model``'s environments reach on a ``grid``³ grid:
    ``base_fill_percent`` (the base keep-out box's share), ``low``/``high`` (the reachable
    interval, percent; ``0, 0`` when no obstacle clears the base within the draw budget)
    and ``room`` (False then). Bounded: the pilot draws a bounded number of candidates."""
    check_grid(grid)
    cube = Grid(grid, model.reach_m)
    keep_lo, keep_hi = base_keepout(model, cube)
    fill = keepout_percent(keep_lo, keep_hi, cube)
    try:
        voxels = _mean_obstacle_voxels(model, cube, 0)
    except NoRoomForObstacles:
        return {"grid": int(grid), "base_fill_percent": fill, "low": 0.0, "high": 0.0, "room": False}
    free = 1.0 - np.prod(keep_hi - keep_lo + 1) / cube.n_voxels
    p = voxels / (free * cube.n_voxels)
    return {"grid": int(grid), "base_fill_percent": fill, "low": float(100.0 * voxels / cube.n_voxels),
            "high": float(100.0 * free * (1.0 - (1.0 - p) ** MAX_MEAN_OBSTACLES)), "room": True}


def reachable_density_range(robot: str, grid: int) -> tuple[float, float]:
    """Mean occupancy reachable with the default obstacles, percent ``(low, high)``.

    ``low``: one obstacle per environment. ``high``: :data:`MAX_MEAN_OBSTACLES` obstacles
    per environment, estimated with independent placement over the voxels outside the
    base keep-out box. ``(0, 0)`` when no obstacle clears the base (:func:`density_facts`).
    """
    facts = density_facts(load_robot(robot), grid)
    return facts["low"], facts["high"]


def _calibrate(stream: ObstacleStream, u: np.ndarray, v: np.ndarray, size: int, target: float, mean: float):
    """Adjust the mean obstacle count until the achieved occupancy is within tolerance.

    Occupancy follows ``1 − (1 − p)^n̄`` roughly, so ``n̄`` is rescaled by the ratio of
    ``log(1 − x)`` at the target and at the achieved value. Returns the best
    ``(mean, indptr, voxels)`` seen.
    """
    best = None
    for _ in range(CALIBRATION_ROUNDS):
        indptr, voxels = _build(stream, obstacle_counts(mean, u, v), size)
        achieved = _percent(indptr, size)
        error = abs(achieved / target - 1.0)
        if best is None or error < best[0]:
            best = (error, mean, indptr, voxels)
        if error <= CALIBRATION_TOLERANCE:
            break
        mean *= np.log1p(-target / 100.0) / np.log1p(-min(achieved, 99.0) / 100.0)
    return best[1:]


def generate_environments(
    robot: str, grid: int, density: str | float, count: int, seed: int, progress: Progress = None
) -> EnvironmentSet:
    """``count`` seeded environments whose mean occupancy is the target density.

    Raises ``ParameterError`` for bad arguments and for a target outside
    :func:`reachable_density_range` (the message states the interval).
    ``progress(done, total)`` reports calibration rounds then the final build.
    """
    model = load_robot(robot)
    check_grid(grid)
    label, target = parse_density(density)
    require(isinstance(count, (int, np.integer)) and not isinstance(count, bool) and count >= 1,
            "count", f"{count!r} environments", "an integer >= 1")
    require(isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0,
            "seed", f"{seed!r} is not a non-negative integer", "an integer >= 0")
    facts = density_facts(model, grid)
    low, high = facts["low"], facts["high"]
    if not low <= target <= high:
        raise ParameterError(
            "density",
            f"{target:g} % is not reachable for {robot} on a {grid}³ grid with the default obstacles "
            f"(its base fills {facts['base_fill_percent']:.0f} % of the grid)",
            f"{low:.3g} % to {high:.3g} %",
        )
    cube = Grid(grid, model.reach_m)
    rng = np.random.default_rng(np.random.SeedSequence([seed, COUNT_STREAM]))
    u, v = rng.random(count), rng.random(count)
    stream = ObstacleStream(model, cube, seed, OBSTACLE_STREAM)
    p = _mean_obstacle_voxels(model, cube, seed) / cube.n_voxels
    mean = max(np.log1p(-target / 100.0) / np.log1p(-p), 1.0)
    pilot = min(count, PILOT_ENVIRONMENTS)
    if progress:
        progress(0, count)
    mean, _, _ = _calibrate(stream, u[:pilot], v[:pilot], grid, target, mean)
    _, indptr, voxels = _calibrate(stream, u, v, grid, target, mean)
    if progress:
        progress(count, count)
    return EnvironmentSet(robot, grid, label, target, _percent(indptr, grid), seed, indptr, voxels)
