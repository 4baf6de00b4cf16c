<!-- Base pad of block-stacking (ours: Ravens has no such task): 5 x 5 x 0.5 cm. Static (mocap). -->
<mujoco model="stacking_base">
  <worldbody>
    <body name="stacking_base" mocap="true">
      <geom name="pad" type="box" pos="0 0 0.0025" size="0.025 0.025 0.0025" rgba="0.3 0.3 0.8 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
