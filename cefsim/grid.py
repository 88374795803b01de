"""The voxel grid of SPEC §1.

The environment is an axis-aligned cube of side ``2·reach`` centred on the robot base,
split into ``G × G × G`` voxels. Voxel ``(x, y, z)`` has linear index ``x + G·y + G²·z``.
All voxel sets in cefsim are 1-D arrays of linear indices (int32, ascending, unique)
unless a docstring says otherwise; dense masks are bool arrays of shape ``(G³,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import require

MIN_GRID = 8
MAX_GRID = 128
GRID_ALLOWED = f"a power of two from {MIN_GRID} to {MAX_GRID}"

# The six axis directions (dx, dy, dz), in the order -x, +x, -y, +y, -z, +z.
DIRECTIONS = np.array(
    [[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.int64
)


def check_grid(size: int, field: str = "grid") -> int:
    """Validate a grid size ``G`` and return ``k = log2 G``."""
    require(
        isinstance(size, (int, np.integer)) and MIN_GRID <= size <= MAX_GRID and size & (size - 1) == 0,
        field,
        f"{size!r} is not a valid grid size",
        GRID_ALLOWED,
    )
    return int(size).bit_length() - 1


@dataclass(frozen=True)
class Grid:
    """A cubic voxel grid.

    Attributes
    ----------
    size : int
        ``G``, voxels per axis (power of two).
    reach_m : float
        Half the cube's side, in metres; the cube spans ``[-reach, reach]`` on each axis.
    """

    size: int
    reach_m: float

    def __post_init__(self) -> None:
        check_grid(self.size)
        require(self.reach_m > 0, "reach_m", f"{self.reach_m!r} is not positive", "> 0 m")

    @property
    def k(self) -> int:
        """Bits per coordinate, ``log2 G``."""
        return self.size.bit_length() - 1

    @property
    def n_voxels(self) -> int:
        """``G³``."""
        return self.size**3

    @property
    def voxel_m(self) -> float:
        """Edge length of one voxel, in metres."""
        return 2.0 * self.reach_m / self.size

    def coords(self, index: np.ndarray) -> np.ndarray:
        """Linear indices, shape ``(n,)`` → integer coordinates, shape ``(n, 3)``."""
        return index_to_coords(np.asarray(index), self.size)

    def index(self, coords: np.ndarray) -> np.ndarray:
        """Integer coordinates, shape ``(n, 3)`` → linear indices, shape ``(n,)`` (int64)."""
        return coords_to_index(np.asarray(coords), self.size)

    def voxel_of_points(self, points_m: np.ndarray) -> np.ndarray:
        """Points in metres, shape ``(n, 3)`` → integer voxel coordinates, shape ``(n, 3)``,
        clipped to the grid."""
        c = np.floor((np.asarray(points_m, dtype=np.float64) + self.reach_m) / self.voxel_m)
        return np.clip(c, 0, self.size - 1).astype(np.int64)

    def centres_m(self, index: np.ndarray) -> np.ndarray:
        """Linear indices, shape ``(n,)`` → voxel centres in metres, shape ``(n, 3)``."""
        return (self.coords(index) + 0.5) * self.voxel_m - self.reach_m

    def mask(self, voxels: np.ndarray) -> np.ndarray:
        """Voxel indices → dense bool mask of shape ``(G³,)``."""
        return to_mask(voxels, self.size)


def index_to_coords(index: np.ndarray, size: int) -> np.ndarray:
    """Linear indices, shape ``(n,)`` → coordinates ``(x, y, z)``, shape ``(n, 3)`` (int64)."""
    index = np.asarray(index, dtype=np.int64)
    return np.stack([index % size, (index // size) % size, index // (size * size)], axis=-1)


def coords_to_index(coords: np.ndarray, size: int) -> np.ndarray:
    """Coordinates, shape ``(..., 3)`` → linear indices ``x + G·y + G²·z`` (int64)."""
    coords = np.asarray(coords, dtype=np.int64)
    return coords[..., 0] + size * coords[..., 1] + size * size * coords[..., 2]


def to_mask(voxels: np.ndarray, size: int) -> np.ndarray:
    """Voxel indices → dense bool mask of shape ``(G³,)``."""
    mask = np.zeros(size**3, dtype=bool)
    mask[np.asarray(voxels, dtype=np.int64)] = True
    return mask


def exposed_faces(critical: np.ndarray, covered: np.ndarray, size: int) -> int:
    """Number of faces ``(v, d)``, ``v`` in ``critical``, whose neighbour ``v+d`` is not covered.

    This is the CEF of SPEC §5 when ``covered`` is the mask of ``S_m ∪ A_b``. A face on
    the grid boundary counts as exposed.

    Parameters
    ----------
    critical : int array, shape (n,)
        Linear indices of the critical voxels ``C_b``.
    covered : bool array, shape (G³,)
        Dense mask of ``S_m ∪ A_b``.
    size : int
        ``G``.
    """
    critical = np.asarray(critical, dtype=np.int64)
    if critical.size == 0:
        return 0
    c = index_to_coords(critical, size)
    n = c[:, None, :] + DIRECTIONS[None, :, :]
    inside = np.all((n >= 0) & (n < size), axis=-1)
    neighbour = coords_to_index(np.where(inside[..., None], n, 0), size)
    exposed = ~inside | ~covered[neighbour]
    return int(exposed.sum())
