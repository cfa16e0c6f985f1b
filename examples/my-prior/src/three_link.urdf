<?xml version="1.0"?>
<!-- A 3-link planar arm of the example crate: joints about +x, links along +y, motion in
     the y-z plane, gravity (0, 0, -9.81). Uniform rods: COM at mid-link, I = m l^2 / 12. -->
<robot name="three_link_arm">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0.0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="200" velocity="20"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0.5 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.08333333333" ixy="0" ixz="0" iyy="0.08333333333" iyz="0" izz="0.08333333333"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 1.0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="200" velocity="20"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0.4 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.04266666667" ixy="0" ixz="0" iyy="0.04266666667" iyz="0" izz="0.04266666667"/>
    </inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0.8 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="200" velocity="20"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 0.3 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.015" ixy="0" ixz="0" iyy="0.015" iyz="0" izz="0.015"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link3"/>
    <child link="tip"/>
    <origin xyz="0 0.6 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
