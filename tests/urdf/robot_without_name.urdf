<!-- <robot> has no name (urdfdom refuses it). Expect MissingAttribute. -->
<robot>
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="link2"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="joint1" type="revolute"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
  <joint name="joint2" type="revolute"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="link1"/><child link="link2"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
</robot>
