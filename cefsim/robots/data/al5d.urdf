<?xml version="1.0"?>
<!--
  Lynxmotion AL5D, 4 DOF, collision model for cefsim.

  Kinematics: the public modified DH table (a_{i-1}, d_i, alpha_{i-1}, theta offset, limits)
  of spec/robots.md, kept at its published lengths (the paper quotes a 27 cm reach; this
  model is longer, about 0.32 m shoulder to wrist, and cefsim reports the reach it computes):
    base      0,       -0.06858, pi,   pi/2,            +-pi/2
    shoulder  0.002,    0,       pi/2, pi,              +-pi/2
    elbow     0.14679,  0,       pi,   -0.0427,         +-pi/2
    wrist     0.17751,  0,       pi,   -0.0427 - pi/2,  +-pi/2
    tool      0.07719 along x of the wrist frame (fixed).
  Modified DH joint i becomes a URDF joint with origin xyz (a_{i-1}, -sin(alpha_{i-1}) d_i,
  cos(alpha_{i-1}) d_i), rpy (alpha_{i-1}, 0, 0), axis z. URDF has no joint offset, so the
  URDF joint angle is the full DH angle theta = q + offset and the limits are shifted by
  the offset (offset +- pi/2).

  Collision geometry (ESTIMATES, measured sizes from spec/robots.md):
    base      round base r 0.050 m, height 0.042 m, modelled as the 0.10 x 0.10 x 0.042 m box
              that contains it;
    link 1    rotating base plate between the base top (0.042 m) and the shoulder frame
              (0.06858 m), box 0.08 x 0.08 m;
    link 2    upper arm capsule r 0.020 m, shoulder to elbow;
    link 3    forearm capsule r 0.016 m, elbow to wrist;
    link 4    wrist and gripper capsule r 0.025 m, wrist to tool point.
  Inertials are placeholders (0.1 kg at the link frame); cefsim uses kinematics only.
-->
<robot name="al5d">
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.021" rpy="0 0 0"/><geometry><box size="0.1 0.1 0.042"/></geometry></collision>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- link 1 z points down (alpha = pi): z from 0 to 0.02658 reaches the base top -->
    <collision><origin xyz="0 0 0.01329" rpy="0 0 0"/><geometry><box size="0.08 0.08 0.02658"/></geometry></collision>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0.073395 0 0" rpy="0 1.5707963267948966 0"/><geometry><capsule radius="0.02" length="0.14679"/></geometry></collision>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0.088755 0 0" rpy="0 1.5707963267948966 0"/><geometry><capsule radius="0.016" length="0.17751"/></geometry></collision>
  </link>
  <link name="link_4">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0.038595 0 0" rpy="0 1.5707963267948966 0"/><geometry><capsule radius="0.025" length="0.07719"/></geometry></collision>
  </link>
  <link name="tool">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>

  <joint name="joint_base" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.06858" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="3.141592653589793" effort="5" velocity="1"/>
  </joint>
  <joint name="joint_shoulder" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.002 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="1.5707963267948966" upper="4.71238898038469" effort="5" velocity="1"/>
  </joint>
  <joint name="joint_elbow" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.14679 0 0" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.6134963267948966" upper="1.5280963267948966" effort="5" velocity="1"/>
  </joint>
  <joint name="joint_wrist" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0.17751 0 0" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.1842926535897932" upper="-0.0427" effort="5" velocity="1"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link_4"/><child link="tool"/>
    <origin xyz="0.07719 0 0" rpy="0 0 0"/>
  </joint>
</robot>
