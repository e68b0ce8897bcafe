<!-- One link, no joint: 0 DOF. Expect NoMovingJoints. -->
<robot name="bad">
  <link name="base"/>
</robot>
