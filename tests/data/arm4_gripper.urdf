<?xml version="1.0"?>
<!-- Test robot for ident (not a real machine): four identified joints with tilted
     frames (rpy != 0), an unaligned revolute axis, a prismatic joint, full
     inertia tensors with products of inertia, and a gripper finger joint that
     the tests lock. Written by hand for tests/ident. -->
<robot name="arm4_gripper">
  <link name="base">
    <inertial><origin xyz="0 0 0.05"/><mass value="4.0"/>
      <inertia ixx="0.02" iyy="0.02" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="a1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0.01 -0.02 0.20" rpy="0.05 -0.03 0.4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" velocity="2.0" effort="100"/>
  </joint>
  <link name="l1">
    <inertial><origin xyz="0.03 0.01 0.08" rpy="0.1 0.2 -0.1"/><mass value="3.2"/>
      <inertia ixx="0.031" iyy="0.027" izz="0.019" ixy="0.0021" ixz="-0.0013" iyz="0.0009"/></inertial>
  </link>
  <joint name="a2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 0.02 0.15" rpy="1.2 0.3 -0.2"/>
    <axis xyz="0.3 0.9 0.2"/>
    <limit lower="-1.8" upper="1.6" velocity="2.5" effort="80"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="0.22 -0.01 0.02" rpy="0 0 0.3"/><mass value="2.1"/>
      <inertia ixx="0.008" iyy="0.041" izz="0.039" ixy="-0.0017" ixz="0.0011" iyz="-0.0006"/></inertial>
  </link>
  <joint name="a3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.40 0.01 -0.02" rpy="-0.4 0.1 0.7"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.10" upper="0.25" velocity="0.5" effort="300"/>
  </joint>
  <link name="l3">
    <inertial><origin xyz="0.10 0.02 -0.01" rpy="0.2 -0.1 0"/><mass value="1.4"/>
      <inertia ixx="0.004" iyy="0.012" izz="0.011" ixy="0.0008" ixz="-0.0005" iyz="0.0003"/></inertial>
  </link>
  <joint name="a4" type="revolute">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0.18 0 0.03" rpy="0 1.5707963 0.25"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" velocity="4.0" effort="30"/>
  </joint>
  <link name="l4">
    <inertial><origin xyz="0.01 0.03 0.05" rpy="0.3 0 0.1"/><mass value="0.8"/>
      <inertia ixx="0.0021" iyy="0.0017" izz="0.0012" ixy="0.0002" ixz="0.0001" iyz="-0.0003"/></inertial>
  </link>
  <joint name="finger" type="prismatic">
    <parent link="l4"/><child link="finger_link"/>
    <origin xyz="0.02 0.01 0.09" rpy="0 0 0.5"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" velocity="0.1" effort="20"/>
  </joint>
  <link name="finger_link">
    <inertial><origin xyz="0 0.01 0.03"/><mass value="0.3"/>
      <inertia ixx="0.0002" iyy="0.0001" izz="0.00015" ixy="0.00001" ixz="0" iyz="0.00002"/></inertial>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="l4"/><child link="tool0"/><origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
