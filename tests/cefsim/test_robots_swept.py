"""Swept spaces are conservative for every shape kind (SPEC §1, §16): mesh vertices and
sampled surface points of every link, at configurations along motions, lie in swept voxels."""

import numpy as np
import pytest

from cefsim.grid import Grid
from cefsim.motion_set import generate_motion_set
from cefsim.robots import ROBOTS, load_robot, register_robot_file

from .robot_files import surface_points, write_arm


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    import os

    folder = tmp_path_factory.mktemp("arm")
    os.environ.setdefault("CEFSIM_ROBOT_DIR", str(folder / "robots"))
    return register_robot_file(write_arm(folder / "src")).name


@pytest.mark.parametrize("grid", [32, 64])
@pytest.mark.parametrize("name", ROBOTS + ("arm",))
def test_every_surface_point_lies_in_the_swept_space(name, grid, arm):
    name = arm if name == "arm" else name
    robot = load_robot(name)
    ms = generate_motion_set(name, 12, 6, grid, 4)
    cube = Grid(grid, ms.reach_m)
    shapes = surface_points(robot, 60, 1)
    assert sum(len(p) for _, p in shapes) > 0
    rng = np.random.default_rng(2)
    checked = 0
    for m in range(ms.n_motions):
        q0, q1 = ms.poses[ms.edges[m]]
        t = np.concatenate([[0.0, 1.0], rng.random(6)])
        frames = robot.fk(q0 + t[:, None] * (q1 - q0))
        swept = ms.swept(m)
        for link, points in shapes:
            world = np.einsum("nij,kj->nki", frames[:, link, :3, :3], points) + frames[:, link, None, :3, 3]
            voxels = cube.index(cube.voxel_of_points(world.reshape(-1, 3)))
            assert np.isin(voxels, swept).all(), f"{name}: a point of link {robot.link_names[link]} outside motion {m}"
            checked += world.size // 3
    assert checked > 1000
