<!-- A 4 cm cube (Ravens block). Free, graspable. -->
<mujoco model="block">
  <worldbody>
    <body name="block">
      <freejoint/>
      <geom name="box" type="box" size="0.02 0.02 0.02" mass="0.05" rgba="0.5 0.5 0.5 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
