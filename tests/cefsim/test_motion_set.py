"""Motion sets: sampling, edges, conservative swept spaces, determinism, errors, export."""

import io

import numpy as np
import pybullet
import pytest

from cefsim.errors import ParameterError
from cefsim.grid import Grid
from cefsim import motion_set as ms_module
from cefsim.motion_set import MotionSet, SweptPart, assemble_motion_set, generate_motion_set, generate_roadmap, sweep_ranges, sweep_roadmap
from cefsim.robots import ROBOTS, load_robot
from cefsim.robots import bullet
from cefsim.voxelize import segment_cube_distance2

GRID = 16


@pytest.fixture(scope="module", params=ROBOTS)
def motion_set(request):
    return generate_motion_set(request.param, 48, 96, GRID, 7)


def independent_self_collision(robot, q):
    """Any penetration between links that no joint connects and that move relative to each
    other (links whose relative pose pybullet reports equal in two configurations, such
    as a hand and fingers held at zero, touch by design), straight from pybullet."""
    uid, cid = bullet.body(robot), bullet.client()
    parent = {j: pybullet.getJointInfo(uid, j)[16] for j in range(pybullet.getNumJoints(uid))}
    links = [-1] + list(parent)
    pairs = [(a, b) for a in links for b in links if a < b and parent.get(b) != a and moves(robot, a, b)]
    bullet.set_configuration(robot, q)
    return any(
        p[8] < 0 for a, b in pairs for p in pybullet.getClosestPoints(uid, uid, 0.0, a, b, physicsClientId=cid)
    )


def moves(robot, a, b):
    uid, cid = bullet.body(robot), bullet.client()

    def relative(q):
        bullet.set_configuration(robot, q)
        poses = []
        for link in (a, b):
            if link < 0:
                poses.append(np.eye(4))
            else:
                poses.append(bullet.link_frames([pybullet.getLinkState(uid, link, computeForwardKinematics=True, physicsClientId=cid)])[0])
        return np.linalg.inv(poses[0]) @ poses[1]

    low, high = robot.joint_limits.T
    return not np.allclose(relative(low + 0.3 * (high - low)), relative(low + 0.7 * (high - low)), atol=1e-9)


def test_poses_are_within_limits_and_free(motion_set):
    robot = load_robot(motion_set.robot)
    low, high = robot.joint_limits.T
    assert motion_set.poses.shape == (48, robot.dof)
    assert np.all((motion_set.poses >= low) & (motion_set.poses <= high))
    assert not any(independent_self_collision(robot, q) for q in motion_set.poses)


def test_edges_are_the_shortest_unique_pairs(motion_set):
    e = motion_set.edges
    assert e.dtype == np.int32 and e.shape == (96, 2)
    assert np.all(e[:, 0] < e[:, 1]) and len(np.unique(e, axis=0)) == 96
    length = np.linalg.norm(motion_set.poses[e[:, 1]] - motion_set.poses[e[:, 0]], axis=1)
    assert np.all(np.diff(length) >= 0)


def test_swept_spaces_are_sorted_sets_in_the_grid(motion_set):
    assert motion_set.swept_indptr[0] == 0 and motion_set.swept_indptr[-1] == len(motion_set.swept_voxels)
    for m in range(motion_set.n_motions):
        s = motion_set.swept(m)
        assert len(s) > 0 and np.all(np.diff(s) > 0) and s[0] >= 0 and s[-1] < GRID**3


def test_swept_in_parts_is_the_same_motion_set(motion_set, monkeypatch):
    """The service sweeps block-aligned motion ranges on several workers, and the block
    size may change: every split gives the same bytes."""
    whole = motion_set.to_bytes()
    roadmap = generate_roadmap(motion_set.robot, 48, 96, GRID, 7)
    assert np.array_equal(roadmap.edges, motion_set.edges) and np.array_equal(roadmap.poses, motion_set.poses)
    for block, n_shards in ((64, 2), (7, 5), (1, 96)):
        monkeypatch.setattr(ms_module, "SWEEP_BLOCK", block)
        ranges = sweep_ranges(96, GRID, n_shards)
        assert len(ranges) == min(n_shards, -(-96 // block)) and all(a % block == 0 for a, _ in ranges)
        parts = [SweptPart.from_bytes(sweep_roadmap(roadmap, a, b).to_bytes()) for a, b in ranges]
        assert assemble_motion_set(roadmap, parts).to_bytes() == whole
    monkeypatch.setattr(ms_module, "SWEEP_BLOCK", 8)
    with pytest.raises(ParameterError, match="block-aligned"):
        sweep_roadmap(roadmap, 3, 10)
    with pytest.raises(ParameterError, match="cover"):
        assemble_motion_set(roadmap, parts[:1] + parts[2:])


@pytest.fixture(scope="module", params=ROBOTS)
def fine_motion_set(request):
    return generate_motion_set(request.param, 16, 8, 64, 3)


def test_every_voxel_centre_inside_the_robot_is_swept(fine_motion_set):
    """Probe voxel centres with a tiny pybullet sphere at configurations along motions
    (a fine grid, so that thin links still cover voxel centres)."""
    motion_set = fine_motion_set
    robot = load_robot(motion_set.robot)
    grid = Grid(motion_set.grid, motion_set.reach_m)
    uid, cid = bullet.body(robot), bullet.client()
    link_ids = bullet.indices(robot)[1]
    probe = pybullet.createMultiBody(
        0, pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=1e-6, physicsClientId=cid), physicsClientId=cid
    )
    centres = grid.centres_m(np.arange(grid.n_voxels))
    rng = np.random.default_rng(3)
    probed = 0
    try:
        for m in rng.choice(motion_set.n_motions, 6, replace=False):
            swept = set(motion_set.swept(m).tolist())
            q0, q1 = motion_set.poses[motion_set.edges[m]]
            for t in rng.random(4):
                bullet.set_configuration(robot, q0 + t * (q1 - q0))
                boxes = [pybullet.getAABB(uid, int(k), physicsClientId=cid) for k in link_ids]
                low = np.min([b[0] for b in boxes], axis=0)
                high = np.max([b[1] for b in boxes], axis=0)
                near = np.flatnonzero(np.all((centres >= low) & (centres <= high), axis=1))
                for v in near:
                    pybullet.resetBasePositionAndOrientation(probe, centres[v], [0, 0, 0, 1], physicsClientId=cid)
                    hits = pybullet.getClosestPoints(uid, probe, 0.0, physicsClientId=cid)
                    if any(p[8] < 0 for p in hits):
                        probed += 1
                        assert v in swept, f"voxel {v} inside {motion_set.robot} at t={t:.3f} of motion {m}"
    finally:
        pybullet.removeBody(probe, physicsClientId=cid)
    assert probed > 0


def test_swept_space_is_far_from_everything():
    """Swept spaces are conservative but not the whole grid."""
    ms = generate_motion_set("jaco2", 32, 40, 32, 1)
    assert np.diff(ms.swept_indptr).max() < 0.1 * 32**3


def test_segment_cube_distance_matches_dense_sampling():
    rng = np.random.default_rng(5)
    for _ in range(300):
        a, d = rng.normal(size=3), rng.normal(size=3)
        lo = rng.normal(size=3)
        hi = lo + rng.random(3)
        t = np.linspace(0, 1, 20001)[:, None]
        p = a + t * d
        dense = np.min(np.sum((p - np.clip(p, lo, hi)) ** 2, axis=1))
        exact = segment_cube_distance2(a, d, lo, hi)
        assert exact <= dense + 1e-12 and dense - exact < 1e-3 * (1 + dense)


def test_same_seed_same_bits_different_seed_differs():
    a = generate_motion_set("al5d", 40, 60, 16, 11)
    b = generate_motion_set("al5d", 40, 60, 16, 11)
    c = generate_motion_set("al5d", 40, 60, 16, 12)
    assert a.to_bytes() == b.to_bytes()
    assert not np.array_equal(a.poses, c.poses)


def test_progress_reaches_total():
    calls = []
    generate_motion_set("al5d", 20, 30, 8, 0, progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (50, 50) and all(d <= t for d, t in calls)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"grid": 12}, "grid"),
        ({"grid": 7}, "grid"),
        ({"grid": 256}, "grid"),
        ({"n_motions": 11}, "n_motions"),
        ({"n_motions": 0}, "n_motions"),
        ({"n_poses": 0}, "n_poses"),
        ({"n_poses": 1, "n_motions": 1}, "n_poses"),
        ({"seed": -1}, "seed"),
        ({"robot": "kuka"}, "robot"),
    ],
)
def test_bad_parameters_are_refused(kwargs, field):
    args = {"robot": "al5d", "n_poses": 5, "n_motions": 10, "grid": 16, "seed": 0} | kwargs
    with pytest.raises(ParameterError) as error:
        generate_motion_set(**args)
    assert error.value.field == field and error.value.allowed


def test_save_load_round_trip_with_spec_keys(tmp_path, motion_set):
    path = tmp_path / "motion_set.npz"
    motion_set.save(path)
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == sorted(
            ["poses", "edges", "swept_indptr", "swept_voxels", "grid", "reach_m", "robot", "joints"]
        )
        assert z["joints"].tolist() == list(load_robot(motion_set.robot).joint_names)  # SPEC §16
        assert [z[k].dtype for k in ("poses", "edges", "swept_indptr", "swept_voxels")] == [
            np.float64,
            np.int32,
            np.int64,
            np.int32,
        ]
        assert str(z["robot"]) == motion_set.robot and int(z["grid"]) == GRID
    loaded = MotionSet.load(path)
    assert loaded.to_bytes() == motion_set.to_bytes()
    assert MotionSet.from_bytes(motion_set.to_bytes()).reach_m == motion_set.reach_m
    np.load(io.BytesIO(motion_set.to_bytes()), allow_pickle=False).close()
