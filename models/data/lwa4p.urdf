<?xml version="1.0"?>
<!-- Schunk LWA 4P for nmrf, generated from the DH table and capsule set of nmrf/models/lwa4p.py.
     Kinematics: standard DH, base frame at the mounting surface; link i = DH frame i-1 turned by
     Rz(theta0_i + q_i), so joint i turns about its link's z axis; arm_flange_link = DH frame 6.
     Collision geometry: capsules (a cylinder with a sphere on each end) that contain the public
     meshes and capsule sets summarised in shared/notes/lwa4p-geometry.md (see models/lwa4p.py).
     Limits: +-170 deg (joint 3 +-155 deg), 72 deg/s; nmrf:acceleration [rad/s^2]: 250 deg/s^2 for
     joints 1-4 and 500 deg/s^2 for 5-6 (not part of URDF; other parsers ignore the attribute).
     arm_tool_link is the tool (F/T sensor + blunt impactor) on the flange's mounting face, 0.010 m
     beyond the DH flange frame; the nmrf tool option (LENGTH,RADIUS) replaces its cylinder. -->
<robot name="lwa4p" xmlns:nmrf="urn:nmrf:urdf:1">
  <link name="arm_base_link">
    <!-- base: capsule r 0.095 m -->
    <collision name="base"><origin xyz="0.0 0.0 0.07" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.095" length="0.14"/></geometry></collision>
    <collision name="base_cap1"><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.095"/></geometry></collision>
    <collision name="base_cap2"><origin xyz="0.0 0.0 0.14" rpy="0 0 0"/><geometry><sphere radius="0.095"/></geometry></collision>
  </link>
  <link name="arm_1_link">
    <!-- shoulder_ball: capsule r 0.105 m -->
    <collision name="shoulder_ball"><origin xyz="0.0 0.0 0.205" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
  </link>
  <link name="arm_2_link">
    <!-- upper_arm_tube: capsule r 0.08 m -->
    <collision name="upper_arm_tube"><origin xyz="0.175 0.0 0.114" rpy="0.0 1.570796326794897 0.0"/><geometry><cylinder radius="0.08" length="0.46"/></geometry></collision>
    <collision name="upper_arm_tube_cap1"><origin xyz="-0.055 0.0 0.114" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>
    <collision name="upper_arm_tube_cap2"><origin xyz="0.405 0.0 0.114" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>
    <!-- elbow_ball: capsule r 0.105 m -->
    <collision name="elbow_ball"><origin xyz="0.35 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
  </link>
  <link name="arm_3_link"/>
  <link name="arm_4_link">
    <!-- forearm: capsule r 0.105 m -->
    <collision name="forearm"><origin xyz="0.0 0.0 0.1525" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.105" length="0.305"/></geometry></collision>
    <collision name="forearm_cap1"><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
    <collision name="forearm_cap2"><origin xyz="0.0 0.0 0.305" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
    <!-- wrist_ball: capsule r 0.075 m -->
    <collision name="wrist_ball"><origin xyz="0.0 0.0 0.305" rpy="0 0 0"/><geometry><sphere radius="0.075"/></geometry></collision>
  </link>
  <link name="arm_5_link"/>
  <link name="arm_6_link">
    <!-- flange: capsule r 0.05 m -->
    <collision name="flange"><origin xyz="0.0 0.0 0.0425" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.05" length="0.085"/></geometry></collision>
    <collision name="flange_cap1"><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision name="flange_cap2"><origin xyz="0.0 0.0 0.085" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="arm_flange_link"/>
  <link name="arm_tool_link" nmrf:tool="true">
    <collision name="tool"><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry></collision>
  </link>
  <joint name="arm_1_joint" type="revolute">
    <parent link="arm_base_link"/><child link="arm_1_link"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839036" upper="2.96705972839036" velocity="1.256637061435917" effort="100" nmrf:acceleration="4.363323129985824"/>
  </joint>
  <joint name="arm_2_joint" type="revolute">
    <parent link="arm_1_link"/><child link="arm_2_link"/>
    <origin xyz="0.0 0.0 0.205" rpy="-1.570796326794897 -1.570796326794896 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839036" upper="2.96705972839036" velocity="1.256637061435917" effort="100" nmrf:acceleration="4.363323129985824"/>
  </joint>
  <joint name="arm_3_joint" type="revolute">
    <parent link="arm_2_link"/><child link="arm_3_link"/>
    <origin xyz="0.35 0.0 0.0" rpy="3.141592653589793 0.0 1.570796326794897"/><axis xyz="0 0 1"/>
    <limit lower="-2.705260340591211" upper="2.705260340591211" velocity="1.256637061435917" effort="100" nmrf:acceleration="4.363323129985824"/>
  </joint>
  <joint name="arm_4_joint" type="revolute">
    <parent link="arm_3_link"/><child link="arm_4_link"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.570796326794897 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839036" upper="2.96705972839036" velocity="1.256637061435917" effort="100" nmrf:acceleration="4.363323129985824"/>
  </joint>
  <joint name="arm_5_joint" type="revolute">
    <parent link="arm_4_link"/><child link="arm_5_link"/>
    <origin xyz="0.0 0.0 0.305" rpy="1.570796326794897 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839036" upper="2.96705972839036" velocity="1.256637061435917" effort="100" nmrf:acceleration="8.726646259971648"/>
  </joint>
  <joint name="arm_6_joint" type="revolute">
    <parent link="arm_5_link"/><child link="arm_6_link"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.570796326794897 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839036" upper="2.96705972839036" velocity="1.256637061435917" effort="100" nmrf:acceleration="8.726646259971648"/>
  </joint>
  <joint name="arm_flange_joint" type="fixed">
    <parent link="arm_6_link"/><child link="arm_flange_link"/>
    <origin xyz="0.0 0.0 0.075" rpy="0.0 0.0 0.0"/>
  </joint>
  <joint name="arm_tool_joint" type="fixed">
    <parent link="arm_flange_link"/><child link="arm_tool_link"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/>
  </joint>
</robot>
