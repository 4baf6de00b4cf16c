<!-- Base scene: physics options, the table and the workspace mat, lights and a top-down
     orthographic camera. Objects and the UR5e are attached by hclm_jax/env/scene.py.
     Geom groups: 0 table/mat, 1 objects (rendered), 2 visual markers (rendered), 3 robot. -->
<mujoco model="cluttered_ravens">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" solver="Newton" iterations="4" ls_iterations="4" cone="pyramidal"
          integrator="implicitfast">
    <flag warmstart="enable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="table" rgba="0.8 0.78 0.75 1"/>
    <material name="mat" rgba="0.196 0.196 0.196 1"/>
  </asset>
  <default>
    <geom solref="0.01 1" friction="0.6 0.005 0.0001" condim="3"/>
  </default>
  <worldbody>
    <light name="top" pos="0.5 0 1.5" dir="0 0 -1" directional="true"/>
    <!-- The mat is the colliding plane (planes collide everywhere, their size is visual only);
         the table is a larger visual plane just below it. -->
    <geom name="mat" type="plane" pos="0.5 0 0" size="0.25 0.5 0.01" material="mat" group="0"/>
    <geom name="table" type="plane" pos="0.5 0 -0.0005" size="1.0 1.0 0.01" material="table"
          group="0" contype="0" conaffinity="0"/>
    <camera name="top_ortho" pos="0.5 0 1.0" xyaxes="0 -1 0 1 0 0" projection="orthographic"
            fovy="1.0"/>
    <camera name="perspective" pos="1.35 0 0.85" xyaxes="0 1 0 -0.6 0 0.8" fovy="45"/>
  </worldbody>
</mujoco>
