<!-- Red L block of block-insertion: boxes 8x3x4 cm and 3x8x4 cm sharing a 3x3 cm corner.
     Body origin at the corner square centre, mid-height (x to the long arm's end, y to the short arm's). -->
<mujoco model="l_block">
  <worldbody>
    <body name="l_block">
      <freejoint/>
      <geom name="arm_x" type="box" pos="0.025 0 0" size="0.04 0.015 0.02" mass="0.06" rgba="0.8 0.2 0.2 1" group="1"/>
      <geom name="arm_y" type="box" pos="0 0.04 0" size="0.015 0.025 0.02" mass="0.03" rgba="0.8 0.2 0.2 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
