<?xml version="1.0"?>
<!-- UFactory xArm 6 (no gripper): the manipulation chain only, for capstan.
     Numbers from UFactory's published kinematics (xArm-Developer/xarm_ros2,
     xarm6_default_kinematics.yaml and the xarm6 joint limits, BSD-3-Clause, Copyright (c) 2018 UFACTORY
     Inc.), kept as published (rolls of +-1.5708, not pi/2). link_eef is the flange. -->
<robot name="xarm6">
  <link name="link_base"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="link4"/>
  <link name="link5"/>
  <link name="link6"/>
  <link name="link_eef"/>
  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.267" rpy="0 0 0"/>
    <parent link="link_base"/>
    <child link="link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="50.0" velocity="3.14"/>
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5708 0 0"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.059" upper="2.0944" effort="50.0" velocity="3.14"/>
  </joint>
  <joint name="joint3" type="revolute">
    <origin xyz="0.0535 -0.2845 0" rpy="0 0 0"/>
    <parent link="link2"/>
    <child link="link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.927" upper="0.19198" effort="32.0" velocity="3.14"/>
  </joint>
  <joint name="joint4" type="revolute">
    <origin xyz="0.0775 0.3425 0" rpy="-1.5708 0 0"/>
    <parent link="link3"/>
    <child link="link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="32.0" velocity="3.14"/>
  </joint>
  <joint name="joint5" type="revolute">
    <origin xyz="0 0 0" rpy="1.5708 0 0"/>
    <parent link="link4"/>
    <child link="link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.69297" upper="3.141592653589793" effort="32.0" velocity="3.14"/>
  </joint>
  <joint name="joint6" type="revolute">
    <origin xyz="0.076 0.097 0" rpy="-1.5708 0 0"/>
    <parent link="link5"/>
    <child link="link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="20.0" velocity="3.14"/>
  </joint>
  <joint name="joint_eef" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="link6"/>
    <child link="link_eef"/>
  </joint>
</robot>
