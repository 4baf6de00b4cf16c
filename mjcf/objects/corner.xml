<!-- Green corner marker of align-box-corner: visual only (group 2, no collisions), 1 mm thick,
     arms 6 cm x 6 mm along +x and +y from the corner at the body origin. Static (mocap). -->
<mujoco model="corner">
  <worldbody>
    <body name="corner" mocap="true">
      <geom name="arm_x" type="box" pos="0.03 0.003 0.0005" size="0.03 0.003 0.0005" rgba="0.2 0.8 0.3 1" group="2" contype="0" conaffinity="0"/>
      <geom name="arm_y" type="box" pos="0.003 0.03 0.0005" size="0.003 0.03 0.0005" rgba="0.2 0.8 0.3 1" group="2" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
