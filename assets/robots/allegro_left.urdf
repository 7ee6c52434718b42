<?xml version="1.0"?>
<!--
  Allegro Hand V4, left hand: kinematic model for the rig controller.

  Written from the public kinematic facts of the official ROS1 V4 description
  (allegro_hand_description_left), see docs/allegro-and-mocap.md section 2 of the project notes.
  Root link: palm_link (origin on the plane of the finger bases; +z from the wrist toward the
  fingertips, +x out of the palm on the palmar side; fingers flex toward +x).
  Joint order = CAN order: index (joint_0.0-3.0), middle (4.0-7.0), ring (8.0-11.0), thumb (12.0-15.0).
  The link_N.0_tip frames are the centres of the 12 mm fingertip spheres.
  Inertias are boxes around each link (masses from the official description); the collision boxes
  are coarse stand-ins for the meshes, sized from the link lengths.

  Left hand: the right-hand model mirrored about the palm's x-z plane as in Wonik's left descriptions
  (index at -y, thumb at -y; joint_12.0 axis +x, joint_13.0 axis -z, origin rotations mirrored).
  As in those descriptions, the abduction joints joint_0.0, joint_4.0 and joint_8.0 keep axis +z, so
  for the same positive angle they turn the flexed finger toward the same side as on the right hand,
  not the mirrored side: a mirrored posture needs those three angles negated.
  CAVEAT: other left-hand sources (dex-urdf, Wonik's teleop assets) do not mirror the four fingers and
  number the finger next to the thumb as 8.0-11.0. Check on the physical hand which CAN finger is
  next to the thumb before trusting a left-hand mapping.
-->
<robot name="allegro_hand_left">
  <link name="palm_link">
    <inertial>
      <origin xyz="-0.0093 0 -0.0475" rpy="0 0 0"/>
      <mass value="0.4154"/>
      <inertia ixx="7.544356e-04" ixy="0" ixz="0" iyy="3.700397e-04" iyz="0" izz="4.996445e-04"/>
    </inertial>
    <collision>
      <origin xyz="-0.0093 0 -0.0475" rpy="0 0 0"/>
      <geometry><box size="0.0408 0.113 0.095"/></geometry>
    </collision>
  </link>
  <!-- The hand's wrist: where it mounts on the arm (base_link of Wonik's V4 description), 0.095 m
       below palm_link. The robot wrist pose of the action vector R refers to this frame. -->
  <link name="wrist"/>
  <joint name="joint_wrist" type="fixed">
    <parent link="palm_link"/>
    <child link="wrist"/>
    <origin xyz="0 0 -0.095" rpy="0 0 0"/>
  </joint>
  <!-- index finger -->
  <link name="link_0.0">
    <inertial>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="6.476773e-07" ixy="0" ixz="0" iyy="1.016667e-06" iyz="0" izz="1.130907e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_0.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_0.0"/>
    <origin xyz="0 -0.0435 -0.001542" rpy="0.0872665 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
  </joint>
  <link name="link_1.0">
    <inertial>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="1.787587e-05" ixy="0" ixz="0" iyy="1.989135e-05" iyz="0" izz="6.177221e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_1.0" type="revolute">
    <parent link="link_0.0"/>
    <child link="link_1.0"/>
    <origin xyz="0 0 0.0164" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
  </joint>
  <link name="link_2.0">
    <inertial>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="5.498713e-06" ixy="0" ixz="0" iyy="6.599480e-06" iyz="0" izz="3.373713e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_2.0" type="revolute">
    <parent link="link_1.0"/>
    <child link="link_2.0"/>
    <origin xyz="0 0 0.054" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
  </joint>
  <link name="link_3.0">
    <inertial>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="8.776400e-07" ixy="0" ixz="0" iyy="1.175312e-06" iyz="0" izz="9.123280e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_3.0" type="revolute">
    <parent link="link_2.0"/>
    <child link="link_3.0"/>
    <origin xyz="0 0 0.0384" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
  </joint>
  <link name="link_3.0_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="4.032000e-07" ixy="0" ixz="0" iyy="4.032000e-07" iyz="0" izz="4.032000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.012 0.012 0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_3.0_tip" type="fixed">
    <parent link="link_3.0"/>
    <child link="link_3.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <!-- middle finger -->
  <link name="link_4.0">
    <inertial>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="6.476773e-07" ixy="0" ixz="0" iyy="1.016667e-06" iyz="0" izz="1.130907e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_4.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_4.0"/>
    <origin xyz="0 0 0.0007" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
  </joint>
  <link name="link_5.0">
    <inertial>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="1.787587e-05" ixy="0" ixz="0" iyy="1.989135e-05" iyz="0" izz="6.177221e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_5.0" type="revolute">
    <parent link="link_4.0"/>
    <child link="link_5.0"/>
    <origin xyz="0 0 0.0164" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
  </joint>
  <link name="link_6.0">
    <inertial>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="5.498713e-06" ixy="0" ixz="0" iyy="6.599480e-06" iyz="0" izz="3.373713e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_6.0" type="revolute">
    <parent link="link_5.0"/>
    <child link="link_6.0"/>
    <origin xyz="0 0 0.054" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
  </joint>
  <link name="link_7.0">
    <inertial>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="8.776400e-07" ixy="0" ixz="0" iyy="1.175312e-06" iyz="0" izz="9.123280e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_7.0" type="revolute">
    <parent link="link_6.0"/>
    <child link="link_7.0"/>
    <origin xyz="0 0 0.0384" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
  </joint>
  <link name="link_7.0_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="4.032000e-07" ixy="0" ixz="0" iyy="4.032000e-07" iyz="0" izz="4.032000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.012 0.012 0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_7.0_tip" type="fixed">
    <parent link="link_7.0"/>
    <child link="link_7.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <!-- ring finger -->
  <link name="link_8.0">
    <inertial>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="6.476773e-07" ixy="0" ixz="0" iyy="1.016667e-06" iyz="0" izz="1.130907e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0082" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0164"/></geometry>
    </collision>
  </link>
  <joint name="joint_8.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_8.0"/>
    <origin xyz="0 0.0435 -0.001542" rpy="-0.0872665 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.47" upper="0.47" effort="15" velocity="7"/>
  </joint>
  <link name="link_9.0">
    <inertial>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <mass value="0.065"/>
      <inertia ixx="1.787587e-05" ixy="0" ixz="0" iyy="1.989135e-05" iyz="0" izz="6.177221e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.027" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.054"/></geometry>
    </collision>
  </link>
  <joint name="joint_9.0" type="revolute">
    <parent link="link_8.0"/>
    <child link="link_9.0"/>
    <origin xyz="0 0 0.0164" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.196" upper="1.61" effort="15" velocity="7"/>
  </joint>
  <link name="link_10.0">
    <inertial>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <mass value="0.0355"/>
      <inertia ixx="5.498713e-06" ixy="0" ixz="0" iyy="6.599480e-06" iyz="0" izz="3.373713e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0192" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0384"/></geometry>
    </collision>
  </link>
  <joint name="joint_10.0" type="revolute">
    <parent link="link_9.0"/>
    <child link="link_10.0"/>
    <origin xyz="0 0 0.054" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.174" upper="1.709" effort="15" velocity="7"/>
  </joint>
  <link name="link_11.0">
    <inertial>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <mass value="0.0096"/>
      <inertia ixx="8.776400e-07" ixy="0" ixz="0" iyy="1.175312e-06" iyz="0" izz="9.123280e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01335" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0267"/></geometry>
    </collision>
  </link>
  <joint name="joint_11.0" type="revolute">
    <parent link="link_10.0"/>
    <child link="link_11.0"/>
    <origin xyz="0 0 0.0384" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.227" upper="1.618" effort="15" velocity="7"/>
  </joint>
  <link name="link_11.0_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="4.032000e-07" ixy="0" ixz="0" iyy="4.032000e-07" iyz="0" izz="4.032000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.012 0.012 0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_11.0_tip" type="fixed">
    <parent link="link_11.0"/>
    <child link="link_11.0_tip"/>
    <origin xyz="0 0 0.0267" rpy="0 0 0"/>
  </joint>
  <!-- thumb -->
  <link name="link_12.0">
    <inertial>
      <origin xyz="-0.0179 -0.009 0.0145" rpy="0 0 0"/>
      <mass value="0.0176"/>
      <inertia ixx="4.731833e-06" ixy="0" ixz="0" iyy="4.916105e-06" iyz="0" izz="3.575205e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.0179 -0.009 0.0145" rpy="0 0 0"/>
      <geometry><box size="0.0358 0.034 0.0455"/></geometry>
    </collision>
  </link>
  <joint name="joint_12.0" type="revolute">
    <parent link="palm_link"/>
    <child link="link_12.0"/>
    <origin xyz="-0.0182 -0.019333 -0.045987" rpy="0 -1.65806279 1.5707963267948966"/>
    <axis xyz="1 0 0"/>
    <limit lower="0.263" upper="1.396" effort="15" velocity="7"/>
  </joint>
  <link name="link_13.0">
    <inertial>
      <origin xyz="0 0 0.00885" rpy="0 0 0"/>
      <mass value="0.0119"/>
      <inertia ixx="6.916379e-07" ixy="0" ixz="0" iyy="1.060627e-06" iyz="0" izz="1.130907e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.00885" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0177"/></geometry>
    </collision>
  </link>
  <joint name="joint_13.0" type="revolute">
    <parent link="link_12.0"/>
    <child link="link_13.0"/>
    <origin xyz="-0.027 -0.005 0.0399" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.105" upper="1.163" effort="15" velocity="7"/>
  </joint>
  <link name="link_14.0">
    <inertial>
      <origin xyz="0 0 0.0257" rpy="0 0 0"/>
      <mass value="0.038"/>
      <inertia ixx="9.582713e-06" ixy="0" ixz="0" iyy="1.076100e-05" iyz="0" izz="3.611298e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0257" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0514"/></geometry>
    </collision>
  </link>
  <joint name="joint_14.0" type="revolute">
    <parent link="link_13.0"/>
    <child link="link_14.0"/>
    <origin xyz="0 0 0.0177" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.189" upper="1.644" effort="15" velocity="7"/>
  </joint>
  <link name="link_15.0">
    <inertial>
      <origin xyz="0 0 0.0157" rpy="0 0 0"/>
      <mass value="0.0388"/>
      <inertia ixx="7.027488e-06" ixy="0" ixz="0" iyy="8.230579e-06" iyz="0" izz="3.687326e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0157" rpy="0 0 0"/>
      <geometry><box size="0.0275 0.0196 0.0423"/></geometry>
    </collision>
  </link>
  <joint name="joint_15.0" type="revolute">
    <parent link="link_14.0"/>
    <child link="link_15.0"/>
    <origin xyz="0 0 0.0514" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.162" upper="1.719" effort="15" velocity="7"/>
  </joint>
  <link name="link_15.0_tip">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.0168"/>
      <inertia ixx="4.032000e-07" ixy="0" ixz="0" iyy="4.032000e-07" iyz="0" izz="4.032000e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.012 0.012 0.012"/></geometry>
    </collision>
  </link>
  <joint name="joint_15.0_tip" type="fixed">
    <parent link="link_15.0"/>
    <child link="link_15.0_tip"/>
    <origin xyz="0 0 0.0423" rpy="0 0 0"/>
  </joint>
</robot>
