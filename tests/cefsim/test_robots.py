"""Robot models: FK against pybullet, reach, self-collision, errors."""

import numpy as np
import pybullet
import pytest

from cefsim.errors import ParameterError
from cefsim.robots import ROBOTS, load_robot
from cefsim.robots import bullet


def uniform_configs(robot, n, seed):
    low, high = robot.joint_limits.T
    return low + (high - low) * np.random.default_rng(seed).random((n, robot.dof))


@pytest.mark.parametrize("name", ROBOTS)
def test_fk_matches_pybullet_link_poses(name):
    robot = load_robot(name)
    q = uniform_configs(robot, 1000, 0)
    ours, theirs = robot.fk(q), bullet.link_poses(robot, q)
    # pybullet's URDF import and FK are double precision; link_poses composes the URDF link
    # frame from the (double) COM and local inertial frames itself, because getLinkState's
    # worldLinkFrame* fields are computed in float32 (see bullet.link_frames).
    assert np.abs(ours[..., :3, 3] - theirs[..., :3, 3]).max() < 1e-9
    assert np.abs(ours[..., :3, :3] - theirs[..., :3, :3]).max() < 1e-9


URDF_WITH_OFFSET_INERTIAL = """<?xml version="1.0"?>
<robot name="two">
  <link name="a"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="b">
    <inertial><origin xyz="0.0123456789 0 0.3" rpy="0.1 0.2 0.3"/><mass value="1"/>
      <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0 0.15675" rpy="0 3.141592653589793 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
"""


def test_link_frame_is_the_urdf_frame_in_double_precision(tmp_path):
    # The link frame, not the COM frame, even when the inertial origin is offset and
    # rotated; and to 1e-12, which pybullet's own worldLinkFramePosition misses (8.5e-9 m).
    path = tmp_path / "two.urdf"
    path.write_text(URDF_WITH_OFFSET_INERTIAL)
    cid = bullet.client()
    uid = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
    try:
        angle = 1.234567890123
        pybullet.resetJointState(uid, 0, angle, physicsClientId=cid)
        state = pybullet.getLinkState(uid, 0, computeForwardKinematics=True, physicsClientId=cid)
        frame = bullet.link_frames([state])[0]
        c, s = np.cos(angle), np.sin(angle)
        expected = np.array([[-c, s, 0], [s, c, 0], [0, 0, -1.0]])  # Ry(pi) Rz(angle)
        assert np.abs(frame[:3, 3] - [0, 0, 0.15675]).max() < 1e-12
        assert np.abs(frame[:3, :3] - expected).max() < 1e-12
    finally:
        pybullet.removeBody(uid, physicsClientId=cid)


def test_dof_and_published_facts():
    assert [load_robot(n).dof for n in ROBOTS] == [7, 6, 4, 7, 7]
    assert load_robot("panda").joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert load_robot("kuka_iiwa").joint_names == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    # The reach is computed from the model and is at least the published figure.
    assert load_robot("jaco2").reach_m >= 0.9 and load_robot("puma761").reach_m >= 1.5
    assert 0.27 < load_robot("al5d").reach_m < 0.6


@pytest.mark.parametrize("name", ROBOTS)
def test_geometry_stays_inside_the_cube(name):
    robot = load_robot(name)
    frames = robot.fk(uniform_configs(robot, 2000, 1))
    assert convex_far(robot, frames) <= robot.reach_m + 1e-9
    segments = robot.capsule_segments(frames)
    far = np.linalg.norm(segments, axis=-1).max(axis=-1) + robot.capsules.radius
    far = far if far.size else np.zeros(1)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # (8, 3)
    poses = robot.box_poses(frames)
    local = corners[None, :, :] * robot.boxes.half[:, None, :]  # (B, 8, 3)
    world = np.einsum("nbij,bkj->nbki", poses[..., :3, :3], local) + poses[:, :, None, :3, 3]
    assert far.max() <= robot.reach_m + 1e-9
    assert np.linalg.norm(world, axis=-1).max(initial=0) <= robot.reach_m + 1e-9


def convex_far(robot, frames):
    """Farthest hull vertex of the convex solids from the base origin over ``frames``, m."""
    c, poses = robot.convexes, robot.convex_poses(frames)
    far = 0.0
    for k in range(len(c)):
        v = c.vertices[c.vertex_ptr[k] : c.vertex_ptr[k + 1]]
        world = v[None] @ np.swapaxes(poses[:, k, :3, :3], 1, 2) + poses[:, k, None, :3, 3]
        far = max(far, np.linalg.norm(world, axis=-1).max())
    return far


@pytest.mark.parametrize("name", ROBOTS)
def test_stretched_arm_reaches_close_to_the_bound(name):
    robot = load_robot(name)
    frames = robot.fk(uniform_configs(robot, 20000 if len(robot.capsules.link) else 3000, 2))
    far = np.linalg.norm(robot.capsule_segments(frames), axis=-1).max(axis=-1) + robot.capsules.radius
    far = max(far.max(initial=0), convex_far(robot, frames))
    # The bound is the chain's length plus each link's extent; mesh links are not
    # straight tubes along the chain, so theirs is looser than the paper robots'.
    assert far > (0.85 if name in ("jaco2", "puma761", "al5d") else 0.6) * robot.reach_m


def test_self_collision_is_detected():
    robot = load_robot("al5d")
    # Shoulder at its lower limit points the upper arm straight down through the base.
    down = np.array([[np.pi / 2, np.pi / 2, -0.0427, -0.0427 - np.pi / 2]])
    up = np.array([[np.pi / 2, 3 * np.pi / 2 - 0.1, -0.0427, -0.0427 - np.pi / 2]])
    assert bullet.self_colliding(robot, np.concatenate([down, up])).tolist() == [True, False]


def test_collision_pairs_skip_joined_links_only():
    robot = load_robot("jaco2")
    pairs = {tuple(p) for p in bullet.collision_pairs(robot).tolist()}
    assert (0, 1) not in pairs and (1, 2) not in pairs
    assert (0, 2) in pairs and (2, 7) in pairs


def test_one_client_per_process():
    assert bullet.client() == bullet.client()
    assert pybullet.isConnected(bullet.client())


def test_unknown_robot_is_refused():
    with pytest.raises(ParameterError) as error:
        load_robot("r2d2")
    assert error.value.field == "robot" and "jaco2" in str(error.value)
