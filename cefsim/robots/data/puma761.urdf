<?xml version="1.0"?>
<!--
  PUMA 761, 6 DOF, collision model for cefsim.

  No public PUMA 761 model exists (spec/robots.md). This model is the PUMA 762 geometry
  SCALED BY 1.2 to the paper's 150 cm reach: the 762's Craig (modified) DH parameters
  a2 0.650, a3 0, d3 0.190, d4 0.600 m, alpha = 0, -90, 0, -90, 90, -90 deg, reach
  a2 + d4 = 1.25 m  ->  a2 0.780, d3 0.228, d4 0.720 m (a2 + d4 = 1.50 m).
  Following Craig, the base frame is at the shoulder (d1 = 0); the pedestal hangs below it.
  Modified DH joint i becomes a URDF joint with origin xyz (a_{i-1}, -sin(alpha_{i-1}) d_i,
  cos(alpha_{i-1}) d_i), rpy (alpha_{i-1}, 0, 0), axis z.

  ESTIMATES:
  - joint limits: the PUMA 560's (+-160, +-110, +-135, +-266, +-100, +-266 deg);
  - link sizes: the PUMA 560 mesh measurements scaled by 1.737 (= 1.50 m / the 560's
    a2 + d4 = 0.8636 m): upper arm cross-section 0.30 x 0.14 -> 0.52 x 0.243 m, forearm
    0.15 x 0.09 -> 0.26 x 0.156 m, wrist diameter 0.09 -> 0.156 m, pedestal radius
    0.2 -> 0.347 m (a 0.694 m square box, which contains the round pedestal);
  - pedestal height 0.672 * 1.737 = 1.167 m below the shoulder (the 560's d1, scaled);
    the pedestal stops 0.45 m below the shoulder, the trunk capsule (r 0.2 m) fills the gap;
  - upper arm and forearm boxes extend half their height past the joints (the housings);
    the forearm box stops 0.088 m short of the wrist centre, where the wrist sphere
    (r 0.078 m) sits; link 4 (forearm roll) is inside that geometry and has none of its own;
  - tool flange 0.12 m past the wrist centre, capsule r 0.05 m.
  Inertials are placeholders (1 kg at the link frame); cefsim uses kinematics only.
-->
<robot name="puma761">
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- pedestal: z from -1.167 to -0.45 -->
    <collision><origin xyz="0 0 -0.8085" rpy="0 0 0"/><geometry><box size="0.694 0.694 0.717"/></geometry></collision>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- trunk: segment z -0.25 .. 0, r 0.2 -->
    <collision><origin xyz="0 0 -0.125" rpy="0 0 0"/><geometry><capsule radius="0.2" length="0.25"/></geometry></collision>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- upper arm along x from the shoulder to the elbow (0.78), 0.26 housings at both ends -->
    <collision><origin xyz="0.39 0 0" rpy="0 0 0"/><geometry><box size="1.30 0.52 0.243"/></geometry></collision>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- forearm along y from -0.13 (elbow housing) to 0.632 (0.088 short of the wrist centre) -->
    <collision><origin xyz="0 0.251 0" rpy="0 0 0"/><geometry><box size="0.26 0.762 0.156"/></geometry></collision>
  </link>
  <link name="link_4">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link_5">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- wrist sphere at the wrist centre -->
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.078"/></geometry></collision>
  </link>
  <link name="link_6">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- tool flange: segment z 0.09 .. 0.12, r 0.05 -->
    <collision><origin xyz="0 0 0.105" rpy="0 0 0"/><geometry><capsule radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <link name="flange">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.792526803190927" upper="2.792526803190927" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.9198621771937625" upper="1.9198621771937625" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.78 0 0.228" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.356194490192345" upper="2.356194490192345" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0.72 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-4.642575810304916" upper="4.642575810304916" effort="50" velocity="1"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7453292519943295" upper="1.7453292519943295" effort="50" velocity="1"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-4.642575810304916" upper="4.642575810304916" effort="50" velocity="1"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="link_6"/><child link="flange"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>
</robot>
