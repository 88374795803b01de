"""The density table the API refuses specs with equals the live computation."""

from __future__ import annotations

import pytest

from cefsim import reachability
from cefsim.environments import reachable_density_range
from cefsim.robots import ROBOTS
from cefsim.store import GEOMETRY_VERSION


def test_table_is_current():
    table = reachability._table()
    assert table["geometry_version"] == GEOMETRY_VERSION, "regenerate: python -m cefsim.reachability"
    assert set(table["ranges"]) == set(ROBOTS)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("grid", reachability.GRIDS)
def test_table_equals_live_computation(robot, grid):
    assert reachability.reachable_density_range(robot, grid) == reachable_density_range(robot, grid)
