<?xml version="1.0"?>
<!--
  The planar 3-joint arm of Section 7 of Tatlicioglu, Braganza, Burg and Dawson, "Adaptive
  control of redundant robot manipulators with sub-task objectives" (Robotica 2009), as
  controller-notes.md sections 1 and 8 state it: point masses m = 3.6, 2.6, 2.0 kg at the link
  midpoints, link lengths l = 0.40, 0.36, 0.32 m, no rotational inertia, viscous friction
  8 N m s/rad per joint, joint limits theta_min = [0.5, 0.5, 0.1], theta_max = [2.0, 2.0, 6.0] rad.
  Written for rtarm from the paper (deploy/robots/README.md).

  Frames: the arm moves in the x-y plane of base_link; every joint turns about z; joint i+1 sits
  at (l_i, 0, 0) of link i, so joint angles are relative (theta_i) as in the paper, and the task
  point, the end effector, is the origin of the link "tip" at (l3, 0, 0) of link3 (fixed joint).
  With gravity along -z (rtarm's default) no joint feels it, as in the paper's horizontal plane.

  <limit effort velocity>: the paper states no torque or speed bounds; 0 means "none" for
  rtarm's reader (model/src/urdf.rs). Another tool that enforces them would need real numbers.
-->
<robot name="planar3">
  <link name="base_link"/>

  <link name="link1">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="3.6"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.5" upper="2.0" effort="0" velocity="0"/>
    <dynamics damping="8"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.18 0 0" rpy="0 0 0"/>
      <mass value="2.6"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.5" upper="2.0" effort="0" velocity="0"/>
    <dynamics damping="8"/>
  </joint>

  <link name="link3">
    <inertial>
      <origin xyz="0.16 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="joint3" type="revolute">
    <origin xyz="0.36 0 0" rpy="0 0 0"/>
    <parent link="link2"/>
    <child link="link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.1" upper="6.0" effort="0" velocity="0"/>
    <dynamics damping="8"/>
  </joint>

  <!-- The end effector: the task point of the paper's x(theta). -->
  <link name="tip">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <origin xyz="0.32 0 0" rpy="0 0 0"/>
    <parent link="link3"/>
    <child link="tip"/>
  </joint>
</robot>
