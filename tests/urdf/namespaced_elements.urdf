<!-- Namespaced elements and attributes are not URDF (urdfdom ignores them): the x: link, joint, limit and attributes change nothing. Loads as valid_2dof (2 DOF, joint2 limits -2..2). -->
<robot name="ns" xmlns:x="http://example.com/x">
  <link name="base"/>
  <x:link name="extra"><inertial><mass value="1"/></inertial></x:link>
  <x:joint name="extra_joint" type="revolute"><parent link="link2"/><child link="extra"/></x:joint>
  <link name="link1"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="link2"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="joint1" type="revolute"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="2" effort="10"/></joint>
  <joint name="joint2" type="revolute"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="link1"/><child link="link2"/><axis xyz="0 1 0"/><x:limit lower="-5" upper="5" velocity="6" effort="7"/><limit x:upper="9" lower="-2" upper="2" velocity="2" effort="10"/></joint>
</robot>
