<?xml version="1.0"?>
<!-- Hello Robot Stretch 3 (SE3, DW3 wrist, SG3 gripper): the manipulation chain only, for capstan.
     Numbers from Hello Robot's published stretch_description_SE3_eoa_wrist_dw3_tool_sg3.urdf
     (hello-robot/stretch_urdf, The Clear BSD License, Copyright (c) 2021-2024 Hello Robot Inc.),
     with the virtual base translation joint of stretch_urdf/urdf_utils.py. Wheels, head, cameras and
     fingers are left out: capstan drives the base in the plane itself and the fingers as one aperture. -->
<robot name="stretch3">
  <link name="virtual_base"/>
  <link name="base_link"/>
  <link name="link_mast"/>
  <link name="link_lift"/>
  <link name="link_arm_l4"/>
  <link name="link_arm_l3"/>
  <link name="link_arm_l2"/>
  <link name="link_arm_l1"/>
  <link name="link_arm_l0"/>
  <link name="link_wrist_yaw"/>
  <link name="link_wrist_yaw_bottom"/>
  <link name="link_wrist_pitch"/>
  <link name="link_wrist_roll"/>
  <link name="link_gripper_s3_body"/>
  <link name="link_grasp_center"/>
  <joint name="joint_mobile_base_translation" type="prismatic">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="virtual_base"/>
    <child link="base_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="10" velocity="1"/>
  </joint>
  <joint name="joint_mast" type="fixed">
    <origin xyz="-0.067 0.135 0.0284" rpy="1.5708 0 4.8006E-17"/>
    <parent link="base_link"/>
    <child link="link_mast"/>
  </joint>
  <joint name="joint_lift" type="prismatic">
    <origin xyz="-0.037385 0.1666 0" rpy="-1.5708 1.5708 0"/>
    <parent link="link_mast"/>
    <child link="link_lift"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="1.1" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_arm_l4" type="fixed">
    <origin xyz="-0.2547 0 0" rpy="1.5708 2.4721E-15 -1.5708"/>
    <parent link="link_lift"/>
    <child link="link_arm_l4"/>
  </joint>
  <joint name="joint_arm_l3" type="prismatic">
    <origin xyz="0 0 0.013" rpy="7.68831233799385E-30 2.36716479416092E-30 2.29652732251143E-17"/>
    <parent link="link_arm_l4"/>
    <child link="link_arm_l3"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.13" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_arm_l2" type="prismatic">
    <origin xyz="0 0 0.013" rpy="0 1.57655765344625E-30 -1.66533453693773E-16"/>
    <parent link="link_arm_l3"/>
    <child link="link_arm_l2"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.13" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_arm_l1" type="prismatic">
    <origin xyz="0 0 0.0129999999999981" rpy="-7.63746778746202E-30 -7.88860905221012E-31 1.11022302462516E-16"/>
    <parent link="link_arm_l2"/>
    <child link="link_arm_l1"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.13" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_arm_l0" type="prismatic">
    <origin xyz="0 0 -0.0137499999991968" rpy="7.63746778746202E-30 -3.80121128864402E-15 2.62707547767438E-15"/>
    <parent link="link_arm_l1"/>
    <child link="link_arm_l0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.13" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_wrist_yaw" type="revolute">
    <origin xyz="0.0830000000000654 -0.0307500000000129 0" rpy="-1.5707963267949 0 3.14159265358978"/>
    <parent link="link_arm_l0"/>
    <child link="link_wrist_yaw"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.75" upper="4.0" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_wrist_yaw_bottom" type="fixed">
    <origin xyz="0 0 0" rpy="-3.14159265358979 0 -1.5707963267949"/>
    <parent link="link_wrist_yaw"/>
    <child link="link_wrist_yaw_bottom"/>
  </joint>
  <joint name="joint_wrist_pitch" type="revolute">
    <origin xyz="0 -0.019455 -0.0305" rpy="1.5708 0 3.1416"/>
    <parent link="link_wrist_yaw_bottom"/>
    <child link="link_wrist_pitch"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.57" upper="0.56" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_wrist_roll" type="revolute">
    <origin xyz="-0.018859 -0.024 0.01955" rpy="3.1416 1.5708 0"/>
    <parent link="link_wrist_pitch"/>
    <child link="link_wrist_roll"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="1.0"/>
  </joint>
  <joint name="joint_gripper_s3_body" type="fixed">
    <origin xyz="0 0 0.0209999999993159" rpy="0 0 -3.14159265358975"/>
    <parent link="link_wrist_roll"/>
    <child link="link_gripper_s3_body"/>
  </joint>
  <joint name="joint_grasp_center" type="fixed">
    <origin xyz="0 0 0.23" rpy="-1.5707963267949 -1.5707963267948 0"/>
    <parent link="link_gripper_s3_body"/>
    <child link="link_grasp_center"/>
  </joint>
</robot>
