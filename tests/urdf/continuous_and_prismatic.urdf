<!-- Loads: a continuous joint (nq = 2, nv = 1) then a prismatic joint, whose own <limit> position bounds on the continuous joint are ignored. -->
<robot name="continuous_and_prismatic">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="link2"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="joint1" type="continuous"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="2" effort="10"/></joint>
  <joint name="joint2" type="prismatic"><origin xyz="0 0 0.2" rpy="0 0 0"/><parent link="link1"/><child link="link2"/><axis xyz="1 0 0"/><limit lower="0" upper="0.5" velocity="1" effort="100"/></joint>
</robot>
