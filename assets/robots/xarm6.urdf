<?xml version="1.0"?>
<!--
  UFACTORY xArm6: kinematic model for the rig controller.

  Joint origins from xarm_ros' xarm6_default_kinematics.yaml (the URDF form of the official
  modified-DH table), limits from the SDK's table for type 6 (XARM6_X4; arms with serial >= 1305 have
  slightly narrower J2/J3 limits, see docs/xarm6-protocol.md section 4.2 of the project notes),
  velocity 3.14 rad/s and the official efforts. Every joint turns about its local z.
  link6 is the flange; link_eef is the default tool frame (the flange centre), with the flange
  z-axis pointing down at the zero pose. A real controller reports its own calibrated origins
  through register 8: load that URDF instead of this one for sub-millimetre work.
  No inertial data: the rig drives the arm kinematically from the controller's joint state.
-->
<robot name="xarm6">
  <link name="link_base"/>
  <link name="link1"/>
  <joint name="joint1" type="revolute">
    <parent link="link_base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.267" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853071795862" upper="6.2831853071795862" effort="50" velocity="3.14"/>
  </joint>
  <link name="link2"/>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.059488" upper="2.094395" effort="50" velocity="3.14"/>
  </joint>
  <link name="link3"/>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.0535 -0.2845 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.92699" upper="0.191986" effort="32" velocity="3.14"/>
  </joint>
  <link name="link4"/>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.0775 0.3425 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853071795862" upper="6.2831853071795862" effort="32" velocity="3.14"/>
  </joint>
  <link name="link5"/>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.692969" upper="3.14159265" effort="32" velocity="3.14"/>
  </joint>
  <link name="link6"/>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.076 0.097 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853071795862" upper="6.2831853071795862" effort="20" velocity="3.14"/>
  </joint>
  <link name="link_eef"/>
  <joint name="joint_eef" type="fixed">
    <parent link="link6"/>
    <child link="link_eef"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
