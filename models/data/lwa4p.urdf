<?xml version="1.0"?>
<!-- Schunk LWA 4P for nmrf: written by nmrf.models.lwa4p_urdf from nmrf/models/lwa4p.py
     (DH table, limits, capsules that contain the public geometry of
     shared/notes/lwa4p-geometry.md). Do not edit by hand; regenerate.
     Link i is DH frame i-1 turned by Rz(theta0_i + q_i); arm_flange_link is DH frame 6.
     Capsules are written as a cylinder with a sphere on each end.
     nmrf:acceleration [rad/s^2] is not part of URDF; other parsers ignore it.
     arm_tool_link is the tool (F/T sensor + blunt impactor) on the mounting face; the
     nmrf tool option (LENGTH,RADIUS) replaces its cylinder. -->
<robot name="lwa4p" xmlns:nmrf="urn:nmrf:urdf:1">
  <link name="arm_base_link">
    <collision name="base"><origin xyz="0.0 0.0 0.07" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.095" length="0.14"/></geometry></collision>
    <collision name="base_cap1"><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.095"/></geometry></collision>
    <collision name="base_cap2"><origin xyz="0.0 0.0 0.14" rpy="0 0 0"/><geometry><sphere radius="0.095"/></geometry></collision>
  </link>
  <link name="arm_1_link">
    <collision name="shoulder_ball"><origin xyz="0.0 0.0 0.205" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
  </link>
  <link name="arm_2_link">
    <collision name="upper_arm_tube"><origin xyz="0.175 0.0 0.114" rpy="0.0 1.570796326794897 0.0"/><geometry><cylinder radius="0.08" length="0.46"/></geometry></collision>
    <collision name="upper_arm_tube_cap1"><origin xyz="-0.055 0.0 0.114" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>
    <collision name="upper_arm_tube_cap2"><origin xyz="0.405 0.0 0.114" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>
    <collision name="elbow_ball"><origin xyz="0.35 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
  </link>
  <link name="arm_3_link"/>
  <link name="arm_4_link">
    <collision name="forearm"><origin xyz="0.0 0.0 0.1525" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.105" length="0.305"/></geometry></collision>
    <collision name="forearm_cap1"><origin xyz="0.0 0.0 0.0" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
    <collision name="forearm_cap2"><origin xyz="0.0 0.0 0.305" rpy="0 0 0"/><geometry><sphere radius="0.105"/></geometry></collision>
    <collision name="wrist_ball"><origin xyz="0.0 0.0 0.305" rpy="0 0 0"/><geometry><sphere radius="0.075"/></geometry></collision>
    <collision name="forearm_sara"><origin xyz="0.0 0.028 0.2002" rpy="-0.329269209708946 0.0 0.0"/><geometry><cylinder radius="0.0685" length="0.210297408448131"/></geometry></collision>
    <collision name="forearm_sara_cap1"><origin xyz="0.0 -0.006 0.1007" rpy="0 0 0"/><geometry><sphere radius="0.0685"/></geometry></collision>
    <collision name="forearm_sara_cap2"><origin xyz="0.0 0.062 0.2997" rpy="0 0 0"/><geometry><sphere radius="0.0685"/></geometry></collision>
  </link>
  <link name="arm_5_link"/>
  <link name="arm_6_link">
    <collision name="link6_sara"><origin xyz="0.0 0.0 0.045" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.0725" length="0.08"/></geometry></collision>
    <collision name="link6_sara_cap1"><origin xyz="0.0 0.0 0.005" rpy="0 0 0"/><geometry><sphere radius="0.0725"/></geometry></collision>
    <collision name="link6_sara_cap2"><origin xyz="0.0 0.0 0.085" rpy="0 0 0"/><geometry><sphere radius="0.0725"/></geometry></collision>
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
