<?xml version="1.0"?>
<!--
  Kinova Jaco2, 7 DOF spherical wrist (j2s7s300), collision model for cefsim.

  Kinematics (joint origins, rpy, axes, limits): Kinova's ROS description
  kinova_description/urdf/j2s7s300.xacro, as tabulated in spec/robots.md.
  Every joint axis is local z. Continuous joints are limited to +-pi for sampling.
  Joint 4 limits 30..330 deg and joint 6 limits 65..295 deg are from the same file.

  Collision geometry (ESTIMATES, measured from Kinova's meshes, spec/robots.md):
    base        capsule r 0.041 m over the 0.157 m pedestal
    links 1..3  "arm tubes" capsules r 0.041 m from the link frame to the next joint
    links 4..7  "wrist links" capsules r 0.032 m from the link frame to the next joint
                (link 4 is the forearm; it carries the 0.032 m wrist tube, an estimate)
    hand        box 0.05 x 0.05 x 0.12 m ("about 0.05 m wide and 0.12 m long") on link 7,
                spanning 0.04 .. 0.16 m along the wrist axis, ending at the end-effector frame.
  The end effector is a frame only (fixed joint 0.16 m past joint 7, Kinova's D7).
  Inertials are placeholders (1 kg at the link frame); cefsim uses kinematics only.
  Capsule length is the cylinder part; URDF capsules lie along the local z of <origin>.
-->
<robot name="jaco2">
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.078375" rpy="0 0 0"/><geometry><capsule radius="0.041" length="0.15675"/></geometry></collision>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,0.0016,-0.11875): joint 2 origin -->
    <collision><origin xyz="0 0.0008 -0.059375" rpy="0.0134733 0 0"/><geometry><capsule radius="0.041" length="0.118761"/></geometry></collision>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,-0.205,0): joint 3 origin -->
    <collision><origin xyz="0 -0.1025 0" rpy="1.5707963267948966 0 0"/><geometry><capsule radius="0.041" length="0.205"/></geometry></collision>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,0,-0.205): joint 4 origin -->
    <collision><origin xyz="0 0 -0.1025" rpy="0 0 0"/><geometry><capsule radius="0.041" length="0.205"/></geometry></collision>
  </link>
  <link name="link_4">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,0.2073,-0.0114): joint 5 origin -->
    <collision><origin xyz="0 0.10365 -0.0057" rpy="-1.6257338 0 0"/><geometry><capsule radius="0.032" length="0.207613"/></geometry></collision>
  </link>
  <link name="link_5">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,0,-0.10375): joint 6 origin -->
    <collision><origin xyz="0 0 -0.051875" rpy="0 0 0"/><geometry><capsule radius="0.032" length="0.10375"/></geometry></collision>
  </link>
  <link name="link_6">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- segment (0,0,0) .. (0,0.10375,0): joint 7 origin -->
    <collision><origin xyz="0 0.051875 0" rpy="1.5707963267948966 0 0"/><geometry><capsule radius="0.032" length="0.10375"/></geometry></collision>
  </link>
  <link name="link_7">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- wrist tube (0,0,0) .. (0,0,-0.04), then the hand box to the end-effector frame at z = -0.16 -->
    <collision><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><capsule radius="0.032" length="0.04"/></geometry></collision>
    <collision><origin xyz="0 0 -0.10" rpy="0 0 0"/><geometry><box size="0.05 0.05 0.12"/></geometry></collision>
  </link>
  <link name="end_effector">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>

  <joint name="joint_1" type="continuous">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.15675" rpy="0 3.141592653589793 0"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0.0016 -0.11875" rpy="-1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="0.8203" upper="5.4629" effort="40" velocity="1"/>
  </joint>
  <joint name="joint_3" type="continuous">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 -0.205 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <!-- 30 deg .. 330 deg -->
    <origin xyz="0 0 -0.205" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="0.5235987755982988" upper="5.759586531581287" effort="40" velocity="1"/>
  </joint>
  <joint name="joint_5" type="continuous">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0.2073 -0.0114" rpy="-1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <!-- 65 deg .. 295 deg -->
    <origin xyz="0 0 -0.10375" rpy="1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="1.1344640137963142" upper="5.1487212933832724" effort="20" velocity="1"/>
  </joint>
  <joint name="joint_7" type="continuous">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0 0.10375 0" rpy="-1.5707963267948966 0 3.141592653589793"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="end_effector_joint" type="fixed">
    <parent link="link_7"/><child link="end_effector"/>
    <origin xyz="0 0 -0.16" rpy="3.141592653589793 0 1.5707963267948966"/>
  </joint>
</robot>
