<?xml version="1.0"?>
<!--
  The lesson's 1-DOF robot joint: one revolute joint `joint` about z.

  The moving link has its center of mass on the joint axis (at the origin), so gravity
  (Pinocchio: along -z, i.e. parallel to the axis) produces no torque about z, and its
  inertia about the axis is exactly I = izz = 1 kg·m². The dynamics are therefore the pure
  double integrator of the lesson:

      I q̈ = τ,   I = 1 kg·m²   =>   q̈ = τ

  ixx = iyy = 0.6 kg·m² (a short solid cylinder: izz = m r²/2, ixx = m (3r² + h²)/12 with
  m = 1 kg, r² = 2 m², h² = 1.2 m²) satisfy the triangle inequality of principal moments.
  They do not enter the dynamics: the joint only rotates about z.

  Limits are wide so they never bind in the lesson's runs: ±π rad, 10 rad/s, 100 N·m.
-->
<robot name="joint_1dof">
  <link name="base"/>
  <link name="link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.6" ixy="0" ixz="0" iyy="0.6" iyz="0" izz="1.0"/>
    </inertial>
  </link>
  <joint name="joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="10.0" effort="100.0"/>
  </joint>
</robot>
