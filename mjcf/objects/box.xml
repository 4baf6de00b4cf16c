<!-- Brown box of align-box-corner and the boxes of packing-boxes. Free, graspable. The size is a
     per-episode model field (geom_size); this default is the middle of align-box-corner's range. -->
<mujoco model="box">
  <worldbody>
    <body name="box">
      <freejoint/>
      <geom name="box" type="box" size="0.05 0.05 0.0175" mass="0.1" rgba="0.6 0.4 0.25 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
