<!-- Green bowl of place-red-in-green as a union of boxes: 11.5 cm wide, 3.5 cm tall, 5 mm floor
     and walls. Body origin on the table at its centre. Static (mocap). -->
<mujoco model="bowl">
  <worldbody>
    <body name="bowl" mocap="true">
      <geom name="floor" type="box" pos="0 0 0.0025" size="0.0575 0.0575 0.0025" rgba="0.2 0.7 0.3 1" group="1"/>
      <geom name="wall_px" type="box" pos="0.055 0 0.0175" size="0.0025 0.0575 0.0175" rgba="0.2 0.7 0.3 1" group="1"/>
      <geom name="wall_nx" type="box" pos="-0.055 0 0.0175" size="0.0025 0.0575 0.0175" rgba="0.2 0.7 0.3 1" group="1"/>
      <geom name="wall_py" type="box" pos="0 0.055 0.0175" size="0.0525 0.0025 0.0175" rgba="0.2 0.7 0.3 1" group="1"/>
      <geom name="wall_ny" type="box" pos="0 -0.055 0.0175" size="0.0525 0.0025 0.0175" rgba="0.2 0.7 0.3 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
