<?xml version="1.0"?>
<!--
  Aerial manipulator of coop-aerial: an X-configuration quadrotor carrying a 2-DOF arm.

  Frames (all right-handed, SI units):
    base_link : body frame, origin at the quadrotor's centre of mass, x forward (between rotors 0
                and 1), y left, z up (thrust direction).
    link1     : shoulder joint `joint1`, about base y, at (0, 0, -0.05) m below the base COM.
    link2     : elbow joint `joint2`, about link1 y, 0.10 m below the shoulder along link1 -z.
    gripper   : fixed frame at the arm's tip, 0.10 m along link2 -z, rotated +90 deg about y so that
                at the nominal configuration (joint1, joint2) = (-90, 0) deg - arm straight out along
                base x - the gripper frame has the base frame's axes.
  Zero joint angles hang the arm straight down. The gripper frame is the grasp point (the payload's
  fixed constraint attaches there) and the end-effector frame Sigma_e of the paper.

  Masses/inertias: the base is a 1.5 kg quadrotor; each link is a 0.15 kg rod of 0.1 m; the gripper
  is 0.1 kg lumped at the tip. Total 1.9 kg. Rotor, thrust and torque limits are not URDF data: they
  live in aerial_manipulator.toml beside this file.

  The base's inertial origin coincides with its link origin, so PyBullet's base pose (which is the
  inertial frame's) equals the URDF base frame; the gripper's inertial origin is its link origin, so
  a constraint frame given at the gripper COM is the gripper frame.
-->
<robot name="aerial_manipulator">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0125" ixy="0" ixz="0" iyy="0.0125" iyz="0" izz="0.0225"/>
    </inertial>
    <visual>
      <geometry><box size="0.12 0.12 0.05"/></geometry>
      <material name="body"><color rgba="0.15 0.15 0.18 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0.785398"/>
      <geometry><box size="0.30 0.02 0.015"/></geometry>
      <material name="frame"><color rgba="0.3 0.3 0.35 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 -0.785398"/>
      <geometry><box size="0.30 0.02 0.015"/></geometry>
      <material name="frame"/>
    </visual>
    <visual>
      <origin xyz="0.10607 0.10607 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.005"/></geometry>
      <material name="prop_front"><color rgba="0.85 0.25 0.2 0.8"/></material>
    </visual>
    <visual>
      <origin xyz="0.10607 -0.10607 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.005"/></geometry>
      <material name="prop_front"/>
    </visual>
    <visual>
      <origin xyz="-0.10607 -0.10607 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.005"/></geometry>
      <material name="prop_back"><color rgba="0.2 0.45 0.85 0.8"/></material>
    </visual>
    <visual>
      <origin xyz="-0.10607 0.10607 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.005"/></geometry>
      <material name="prop_back"/>
    </visual>
    <collision>
      <geometry><box size="0.30 0.30 0.06"/></geometry>
    </collision>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 -0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="3.0" velocity="20.0"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="1.3e-4" ixy="0" ixz="0" iyy="1.3e-4" iyz="0" izz="1.0e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.1"/></geometry>
      <material name="arm"><color rgba="0.9 0.7 0.1 1"/></material>
    </visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="3.0" velocity="20.0"/>
    <dynamics damping="0" friction="0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="1.3e-4" ixy="0" ixz="0" iyy="1.3e-4" iyz="0" izz="1.0e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.1"/></geometry>
      <material name="arm"/>
    </visual>
  </link>

  <joint name="gripper_joint" type="fixed">
    <parent link="link2"/>
    <child link="gripper"/>
    <origin xyz="0 0 -0.1" rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="gripper">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.0e-5" ixy="0" ixz="0" iyy="2.0e-5" iyz="0" izz="2.0e-5"/>
    </inertial>
    <visual>
      <geometry><box size="0.03 0.04 0.03"/></geometry>
      <material name="gripper_mat"><color rgba="0.1 0.8 0.3 1"/></material>
    </visual>
  </link>
</robot>
