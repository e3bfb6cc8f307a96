<?xml version="1.0"?>
<!--
  Mobile UR5: a differential-drive base carrying a UR5 arm, a parallel-jaw gripper and a
  wrist RGB-D camera. This file is the single source of truth for kinematics (Pinocchio
  loads it directly) and simulation (dynamoma.sim converts it to MJCF with mujoco.MjSpec).

  Conventions:
  * base_link: on the floor, midway between the driven wheels, x forward, z up. The
    planar base joint (x, y, theta) is added by the loaders, not written here.
  * tool0: UR flange frame, z out of the flange.
  * tcp: midway between the finger pads, z = approach axis, fingers close along +-y.
  * camera_optical: OpenCV optical frame (z forward, x right, y down).
  UR5 kinematics and inertias follow example-robot-data's ur5_robot.urdf; its STL meshes
  are resolved from the installed example-robot-data package at load time.
-->
<robot name="mobile_ur5">
  <material name="chassis"><color rgba="0.25 0.27 0.30 1"/></material>
  <material name="wheel"><color rgba="0.05 0.05 0.05 1"/></material>
  <material name="arm"><color rgba="0.70 0.72 0.75 1"/></material>
  <material name="gripper"><color rgba="0.15 0.15 0.18 1"/></material>
  <material name="camera"><color rgba="0.10 0.30 0.60 1"/></material>

  <!-- ================= differential-drive base ================= -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.20"/>
      <mass value="40.0"/>
      <inertia ixx="1.0" ixy="0" ixz="0" iyy="1.2" iyz="0" izz="1.5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.23"/>
      <geometry><box size="0.52 0.40 0.28"/></geometry>
      <material name="chassis"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.23"/>
      <geometry><box size="0.52 0.40 0.28"/></geometry>
    </collision>
  </link>

  <!-- Driven wheels: radius 0.08 m, separation 0.46 m. Fixed here: wheel spin does not
       move any frame of interest; wheel speeds are computed from (v, omega). -->
  <joint name="left_wheel_mount" type="fixed">
    <parent link="base_link"/><child link="left_wheel"/>
    <origin xyz="0 0.23 0.08" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="left_wheel">
    <inertial><mass value="1.0"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.003"/></inertial>
    <visual><geometry><cylinder radius="0.08" length="0.05"/></geometry><material name="wheel"/></visual>
  </link>
  <joint name="right_wheel_mount" type="fixed">
    <parent link="base_link"/><child link="right_wheel"/>
    <origin xyz="0 -0.23 0.08" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="right_wheel">
    <inertial><mass value="1.0"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.003"/></inertial>
    <visual><geometry><cylinder radius="0.08" length="0.05"/></geometry><material name="wheel"/></visual>
  </link>
  <joint name="front_caster_mount" type="fixed">
    <parent link="base_link"/><child link="front_caster"/>
    <origin xyz="0.20 0 0.04"/>
  </joint>
  <link name="front_caster">
    <inertial><mass value="0.2"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <visual><geometry><sphere radius="0.04"/></geometry><material name="wheel"/></visual>
  </link>
  <joint name="rear_caster_mount" type="fixed">
    <parent link="base_link"/><child link="rear_caster"/>
    <origin xyz="-0.20 0 0.04"/>
  </joint>
  <link name="rear_caster">
    <inertial><mass value="0.2"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <visual><geometry><sphere radius="0.04"/></geometry><material name="wheel"/></visual>
  </link>

  <!-- ================= UR5 arm, mounted on the deck ================= -->
  <joint name="arm_mount" type="fixed">
    <parent link="base_link"/><child link="arm_base_link"/>
    <origin xyz="0.12 0 0.37" rpy="0 0 0"/>
  </joint>
  <link name="arm_base_link">
    <inertial><mass value="4.0"/><inertia ixx="0.00443333156" ixy="0" ixz="0" iyy="0.00443333156" iyz="0" izz="0.0072"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/base.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/base.stl"/></geometry></collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="arm_base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="150.0" lower="-3.14159265359" upper="3.14159265359" velocity="3.15"/>
  </joint>
  <link name="shoulder_link">
    <inertial><mass value="3.7"/><inertia ixx="0.010267495893" ixy="0" ixz="0" iyy="0.010267495893" iyz="0" izz="0.00666"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/shoulder.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/shoulder.stl"/></geometry></collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="150.0" lower="-3.14159265359" upper="0.6" velocity="3.15"/>
  </joint>
  <link name="upper_arm_link">
    <inertial><origin xyz="0 0 0.28"/><mass value="8.393"/><inertia ixx="0.22689067591" ixy="0" ixz="0" iyy="0.22689067591" iyz="0" izz="0.0151074"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/upperarm.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/upperarm.stl"/></geometry></collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="150.0" lower="-3.14159265359" upper="3.14159265359" velocity="3.15"/>
  </joint>
  <link name="forearm_link">
    <inertial><origin xyz="0 0 0.25"/><mass value="2.275"/><inertia ixx="0.049443313556" ixy="0" ixz="0" iyy="0.049443313556" iyz="0" izz="0.004095"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/forearm.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/forearm.stl"/></geometry></collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/><child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="28.0" lower="-6.28318530718" upper="6.28318530718" velocity="3.2"/>
  </joint>
  <link name="wrist_1_link">
    <inertial><mass value="1.219"/><inertia ixx="0.111172755531" ixy="0" ixz="0" iyy="0.111172755531" iyz="0" izz="0.21942"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist1.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist1.stl"/></geometry></collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="28.0" lower="-6.28318530718" upper="6.28318530718" velocity="3.2"/>
  </joint>
  <link name="wrist_2_link">
    <inertial><mass value="1.219"/><inertia ixx="0.111172755531" ixy="0" ixz="0" iyy="0.111172755531" iyz="0" izz="0.21942"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist2.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist2.stl"/></geometry></collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/><child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="28.0" lower="-6.28318530718" upper="6.28318530718" velocity="3.2"/>
  </joint>
  <link name="wrist_3_link">
    <inertial><mass value="0.1879"/><inertia ixx="0.0171364731454" ixy="0" ixz="0" iyy="0.0171364731454" iyz="0" izz="0.033822"/></inertial>
    <visual><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist3.stl"/></geometry><material name="arm"/></visual>
    <collision><geometry><mesh filename="package://example-robot-data/robots/ur_description/meshes/ur5/collision/wrist3.stl"/></geometry></collision>
  </link>
  <joint name="flange" type="fixed">
    <parent link="wrist_3_link"/><child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="tool0"/>

  <!-- ================= parallel-jaw gripper (opening 0 - 0.085 m) ================= -->
  <!-- Palm: x in [-0.03, 0.03], y in [-0.055, 0.055], z in [0, 0.095] from tool0,
       i.e. z in [-0.13, -0.035] in the tcp frame. -->
  <joint name="gripper_mount" type="fixed">
    <parent link="tool0"/><child link="gripper_base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper_base">
    <inertial><origin xyz="0 0 0.05"/><mass value="0.8"/><inertia ixx="8e-4" ixy="0" ixz="0" iyy="8e-4" iyz="0" izz="5e-4"/></inertial>
    <visual><origin xyz="0 0 0.0475"/><geometry><box size="0.06 0.11 0.095"/></geometry><material name="gripper"/></visual>
    <collision><origin xyz="0 0 0.0475"/><geometry><box size="0.06 0.11 0.095"/></geometry></collision>
  </link>
  <!-- Each finger: joint value s = half the opening, inner face at y = +-s in tcp frame;
       finger box z in [-0.035, 0.015] (tcp frame), thickness 0.012, width 0.022. -->
  <joint name="left_finger_joint" type="prismatic">
    <parent link="gripper_base"/><child link="left_finger"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="100.0" lower="0.0" upper="0.0425" velocity="0.2"/>
  </joint>
  <link name="left_finger">
    <inertial><origin xyz="0 0.006 -0.01"/><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 0.006 -0.01"/><geometry><box size="0.022 0.012 0.05"/></geometry><material name="gripper"/></visual>
    <collision><origin xyz="0 0.006 -0.01"/><geometry><box size="0.022 0.012 0.05"/></geometry></collision>
  </link>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="gripper_base"/><child link="right_finger"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="100.0" lower="0.0" upper="0.0425" velocity="0.2"/>
  </joint>
  <link name="right_finger">
    <inertial><origin xyz="0 -0.006 -0.01"/><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 -0.006 -0.01"/><geometry><box size="0.022 0.012 0.05"/></geometry><material name="gripper"/></visual>
    <collision><origin xyz="0 -0.006 -0.01"/><geometry><box size="0.022 0.012 0.05"/></geometry></collision>
  </link>
  <joint name="tcp_joint" type="fixed">
    <parent link="gripper_base"/><child link="tcp"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>

  <!-- ================= wrist RGB-D camera ================= -->
  <!-- On the wrist, 10 cm from the approach axis (along -x of tool0) and 2 cm behind the
       flange, tilted 12 deg toward the axis: the palm covers only the bottom sixth of the
       image, and an object held at the tcp is in view, 0.17 m deep and 22 deg off axis.
       Image "up" points away from the axis: with the fingers closing horizontally the
       camera sits above the gripper and its image is upright. -->
  <joint name="camera_mount" type="fixed">
    <parent link="tool0"/><child link="camera_link"/>
    <origin xyz="-0.10 0 -0.02" rpy="-0.20943951023931956 0 -1.5707963267948966"/>
  </joint>
  <link name="camera_link">
    <inertial><mass value="0.1"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 0 -0.012"/><geometry><box size="0.09 0.03 0.024"/></geometry><material name="camera"/></visual>
  </link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/><child link="camera_optical"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="camera_optical"/>
</robot>
