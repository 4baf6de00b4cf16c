<!-- Container of packing-boxes: 2 mm floor and 2 mm walls, 5 cm tall. The interior (default
     20 x 20 cm) is a per-episode model field: the task resizes floor and walls together.
     Body origin on the table at its centre. Static (mocap). -->
<mujoco model="container">
  <worldbody>
    <body name="container" mocap="true">
      <geom name="floor" type="box" pos="0 0 0.001" size="0.102 0.102 0.001" rgba="0.9 0.6 0.3 1" group="1"/>
      <geom name="wall_px" type="box" pos="0.101 0 0.025" size="0.001 0.102 0.025" rgba="0.9 0.6 0.3 1" group="1"/>
      <geom name="wall_nx" type="box" pos="-0.101 0 0.025" size="0.001 0.102 0.025" rgba="0.9 0.6 0.3 1" group="1"/>
      <geom name="wall_py" type="box" pos="0 0.101 0.025" size="0.1 0.001 0.025" rgba="0.9 0.6 0.3 1" group="1"/>
      <geom name="wall_ny" type="box" pos="0 -0.101 0.025" size="0.1 0.001 0.025" rgba="0.9 0.6 0.3 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
