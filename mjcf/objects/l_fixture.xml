<!-- Fixed grey L fixture of block-insertion: 2 mm walls, 4 cm tall, around the L block's
     outline with 4 mm clearance per side (our choice; generated, see docs/design-notes.md).
     Body origin on the table at the L's corner-square centre, matching l_block.xml. Static (mocap). -->
<mujoco model="l_fixture">
  <worldbody>
    <body name="l_fixture" mocap="true">
      <geom name="wall0" type="box" pos="0.02500 -0.02000 0.02" size="0.04600 0.00100 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
      <geom name="wall1" type="box" pos="0.07000 0.00000 0.02" size="0.00100 0.02100 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
      <geom name="wall2" type="box" pos="0.04400 0.02000 0.02" size="0.02700 0.00100 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
      <geom name="wall3" type="box" pos="0.02000 0.04400 0.02" size="0.00100 0.02700 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
      <geom name="wall4" type="box" pos="0.00000 0.07000 0.02" size="0.02100 0.00100 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
      <geom name="wall5" type="box" pos="-0.02000 0.02500 0.02" size="0.00100 0.04600 0.02" rgba="0.5 0.5 0.5 1" group="1"/>
    </body>
  </worldbody>
</mujoco>
