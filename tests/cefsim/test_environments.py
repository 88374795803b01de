"""Environment sets (densities, keep-out, determinism, errors, export) and the artifact store."""

import numpy as np
import pytest

from cefsim import store as store_module
from cefsim.environments import (
    DENSITY_PRESETS,
    EnvironmentSet,
    base_keepout,
    generate_environments,
    obstacle_sides_m,
    reachable_density_range,
)
from cefsim.errors import ParameterError
from cefsim.grid import Grid
from cefsim.motion_set import MotionSet, generate_motion_set
from cefsim.robots import ROBOTS, load_robot
from cefsim.store import ArtifactStore, environments_key, motion_set_key


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("label", list(DENSITY_PRESETS))
def test_presets_are_reached_within_ten_percent(robot, label):
    envs = generate_environments(robot, 32, label, 400, 2)
    target = DENSITY_PRESETS[label]
    occupancy = 100 * np.diff(envs.obstacle_indptr).mean() / 32**3
    assert envs.density_percent == pytest.approx(occupancy)
    assert abs(envs.density_percent / target - 1) <= 0.10
    assert envs.label == label and envs.target_percent == target and envs.n_environments == 400


@pytest.mark.parametrize("robot", ROBOTS)
def test_obstacles_are_sorted_non_empty_and_clear_of_the_base(robot):
    envs = generate_environments(robot, 32, "D3", 200, 5)
    lo, hi = base_keepout(load_robot(robot), Grid(32, load_robot(robot).reach_m))
    for e in range(envs.n_environments):
        voxels = envs.obstacles(e)
        assert len(voxels) > 0 and np.all(np.diff(voxels) > 0) and voxels[-1] < 32**3
        c = Grid(32, 1.0).coords(voxels)
        assert not np.any(np.all((c >= lo) & (c <= hi), axis=1))


def test_base_keepout_covers_the_base_link():
    robot = load_robot("jaco2")
    grid = Grid(32, robot.reach_m)
    lo, hi = base_keepout(robot, grid)
    base_top = grid.voxel_of_points(np.array([[0, 0, 0.15675 + 0.041]]))[0]
    origin = grid.voxel_of_points(np.zeros((1, 3)))[0]
    assert np.all(lo <= origin) and np.all(origin <= hi) and hi[2] >= base_top[2]


def test_obstacle_sides_scale_with_reach():
    jaco, puma, al5d = (obstacle_sides_m(load_robot(r)) for r in ("jaco2", "puma761", "al5d"))
    assert jaco == pytest.approx((0.05, 0.20))
    assert puma[1] / jaco[1] == pytest.approx(load_robot("puma761").reach_m / load_robot("jaco2").reach_m)
    assert al5d[1] < jaco[1] < puma[1]


def test_custom_density_and_determinism():
    a = generate_environments("jaco2", 16, 2.5, 300, 9)
    b = generate_environments("jaco2", 16, 2.5, 300, 9)
    c = generate_environments("jaco2", 16, 2.5, 300, 10)
    assert a.label == "2.5" and abs(a.density_percent / 2.5 - 1) <= 0.10
    assert a.to_bytes() == b.to_bytes()
    assert not np.array_equal(a.obstacle_voxels[:100], c.obstacle_voxels[:100])


def test_unreachable_density_states_the_interval():
    low, high = reachable_density_range("al5d", 32)
    assert 0 < low < 1 and 4 < high < 100
    for target in (low / 2, high * 1.5):
        with pytest.raises(ParameterError) as error:
            generate_environments("al5d", 32, target, 10, 0)
        assert error.value.field == "density"
        assert f"{low:.3g}" in str(error.value) and f"{high:.3g}" in str(error.value)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"count": 0}, "count"),
        ({"seed": -3}, "seed"),
        ({"grid": 12}, "grid"),
        ({"robot": "kuka"}, "robot"),
        ({"density": "D9"}, "density"),
        ({"density": -1.0}, "density"),
    ],
)
def test_bad_parameters_are_refused(kwargs, field):
    args = {"robot": "jaco2", "grid": 16, "density": "D1", "count": 10, "seed": 0} | kwargs
    with pytest.raises(ParameterError) as error:
        generate_environments(**args)
    assert error.value.field == field and error.value.allowed


def test_save_load_round_trip_with_spec_keys(tmp_path):
    envs = generate_environments("puma761", 16, "D2", 50, 1)
    path = tmp_path / "environments-D2.npz"
    envs.save(path)
    with np.load(path, allow_pickle=False) as z:
        assert {"obstacle_indptr", "obstacle_voxels", "density_percent"} <= set(z.files)
        assert z["obstacle_indptr"].dtype == np.int64 and z["obstacle_voxels"].dtype == np.int32
        assert float(z["density_percent"]) == envs.density_percent
    assert EnvironmentSet.load(path).to_bytes() == envs.to_bytes()
    assert EnvironmentSet.from_bytes(envs.to_bytes()).label == "D2"


def test_store_builds_once_and_reloads(tmp_path):
    store = ArtifactStore(tmp_path)
    builds = []

    def build():
        builds.append(1)
        return generate_motion_set("al5d", 12, 20, 8, 4)

    key = motion_set_key("al5d", 12, 20, 8, 4)
    first = store.get_or_create(key, build, "motion_set")
    again = store.get_or_create(key, build, MotionSet)
    assert builds == [1] and isinstance(again, MotionSet) and again.to_bytes() == first.to_bytes()
    assert [p.name for p in (tmp_path / "motion_set").iterdir()] == [f"{key}.npz"]
    envs_key = environments_key("al5d", 8, "D1", 5, 0)
    envs = store.get_or_create(envs_key, lambda: generate_environments("al5d", 8, "D1", 5, 0), "environments")
    assert store.get_or_create(envs_key, lambda: 1 / 0, EnvironmentSet).to_bytes() == envs.to_bytes()


def test_keys_depend_on_every_parameter_and_the_geometry_version(monkeypatch):
    base = motion_set_key("jaco2", 16384, 32768, 32, 1)
    variants = [
        motion_set_key("puma761", 16384, 32768, 32, 1),
        motion_set_key("jaco2", 16383, 32768, 32, 1),
        motion_set_key("jaco2", 16384, 32767, 32, 1),
        motion_set_key("jaco2", 16384, 32768, 64, 1),
        motion_set_key("jaco2", 16384, 32768, 32, 2),
    ]
    assert len({base, *variants}) == 6
    assert environments_key("jaco2", 32, "D1", 100, 2) != environments_key("jaco2", 32, "D2", 100, 2)
    monkeypatch.setattr(store_module, "GEOMETRY_VERSION", store_module.GEOMETRY_VERSION + 1)
    assert motion_set_key("jaco2", 16384, 32768, 32, 1) != base
