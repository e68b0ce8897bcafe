<?xml version="1.0"?>
<!--
  Planar two-link arm moving in the vertical x-z plane (gravity g = 9.81 m/s² along -z,
  Pinocchio's default), so gravity matters.

  Joints `joint1`, `joint2`: revolute about +y. Links extend along their local +x.
  Rotation about +y by q maps +x to (cos q, 0, -sin q): positive q LOWERS the link.
  At q = 0 both links point along +x (horizontal).

  Parameters (SI):
    l1  = 1.0   length of link 1 (joint2 sits at x = l1 in link1's frame)
    l2  = 0.8   length of link 2 (no body beyond it; l2 does not enter the dynamics)
    m1  = 2.0,  m2  = 1.5        masses
    lc1 = 0.5,  lc2 = 0.4        centers of mass along each link's +x
    I1  = 0.15, I2  = 0.09       inertia about the COM, about the joint axis y (iyy)
    other principal moments (valid rigid bodies): link1 ixx = 0.01, izz = 0.15;
                                                  link2 ixx = 0.005, izz = 0.09

  Closed form, M(q) q̈ + C(q, q̇) q̇ + g(q) = τ, with c2 = cos q2, s2 = sin q2,
  c1 = cos q1, c12 = cos(q1 + q2):
    M11 = I1 + I2 + m1 lc1² + m2 (l1² + lc2² + 2 l1 lc2 c2) = 2.48 + 1.2 c2
    M12 = M21 = I2 + m2 (lc2² + l1 lc2 c2)                  = 0.33 + 0.6 c2
    M22 = I2 + m2 lc2²                                      = 0.33
    h   = -m2 l1 lc2 s2                                     = -0.6 s2
    C   = [[h q̇2, h (q̇1 + q̇2)], [-h q̇1, 0]]   (Christoffel; Ṁ - 2C skew-symmetric)
    g1  = -g ((m1 lc1 + m2 l1) c1 + m2 lc2 c12)             = -9.81 (2.5 c1 + 0.6 c12)
    g2  = -g m2 lc2 c12                                     = -9.81 · 0.6 c12
  g is negative at q = 0: gravity pulls the horizontal links down, toward positive q.
  Checked against Pinocchio (crba, computeCoriolisMatrix, computeGeneralizedGravity).

  Limits: ±π rad, 10 rad/s, 200 N·m (the gravity torque at joint1 is at most 9.81·3.1 ≈ 30 N·m).
-->
<robot name="planar_2link">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.15" iyz="0" izz="0.15"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.4 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="link1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="10.0" effort="200.0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="10.0" effort="200.0"/>
  </joint>
</robot>
