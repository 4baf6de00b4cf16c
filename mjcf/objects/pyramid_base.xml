<!-- Base of stack-block-pyramid: 5 x 15 x 0.5 cm with three pads (one box per pad, so that the
     pads keep their own colours). Body origin on the table at its centre. Static (mocap). -->
<mujoco model="pyramid_base">
  <worldbody>
    <body name="pyramid_base" mocap="true">
      <geom name="pad0" type="box" pos="0 -0.05 0.0025" size="0.025 0.025 0.0025" rgba="0.3 0.3 0.8 1" group="1"/>
      <geom name="pad1" type="box" pos="0 0 0.0025" size="0.025 0.025 0.0025" rgba="0.3 0.8 0.8 1" group="1"/>
      <geom name="pad2" type="box" pos="0 0.05 0.0025" size="0.025 0.025 0.0025" rgba="0.8 0.3 0.8 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
