<mujoco model="ur5e">
  <!--
    UR5e with a suction tool, primitive geoms only (DESIGN section 3).

    Kinematics: standard DH of the UR5e (d1 0.1625, a2 -0.425, a3 -0.3922, d4 0.1333,
    d5 0.0997, d6 0.0996 m; alpha pi/2, 0, 0, pi/2, -pi/2, 0). Each link body's frame is the DH
    frame {i-1}, so every joint turns about its body's local z axis, and a child body sits at
    pos = (a_i, 0, d_i), quat = Rx(alpha_i) in its parent. The shoulder body is turned by pi
    about z so that shoulder_pan = 0 faces world +x, i.e. the workspace (the UR "base" frame
    has the arm reach along -x at zero angles). hclm_jax/env/kinematics.py holds the same
    numbers; tests/test_kinematics.py asserts that this file and that module agree.

    Tool: the body `suction` sits on the flange (DH frame 6), tool axis = flange +z. Its site
    `suction_tip` is at the centre of the bottom face of the cup, 0.1 m from the flange, with
    the flange's orientation (site z = tool axis; pointing down, site x gives the yaw).

    Geoms: all in group 3 (never rendered). Only `suction_cup` collides.
    Links carry published UR5e masses; inertias are cylinder approximations.
    Actuators: one stiff position servo per joint (kp 1e5, armature 3). The armature is large on
    purpose: implicitfast integrates the servos' kv implicitly, but the contact solver sees only
    the mass matrix, so with a light wrist (armature 0.1) it overestimates how far the cup yields
    and a push launched 4 cm blocks at 2.5 m/s (5x the cup's speed); with armature 3 the block
    leaves at about the cup's speed (docs/design-notes.md). kv / kp =
    0.005 s for every joint: a joint target moving at speed v lags by 0.005 v at steady state
    (2.5 mm at 0.5 m/s at the tip); kinematics.servo_ctrl adds that lead to the targets. With
    implicitfast (kv integrated implicitly) the servos are stable for timestep <= 2 kv / kp =
    0.01 s, also with a 1 kg payload. gravcomp cancels the arm's own weight, so the error at
    rest is ~0 (a held object's weight is not compensated: ~0.1 mm sag per kg).
  -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="4"
          ls_iterations="4" cone="pyramidal"/>

  <default>
    <default class="ur5e">
      <joint axis="0 0 1" armature="3" damping="0"/>
      <geom group="3" contype="0" conaffinity="0" density="0" rgba="0.7 0.7 0.72 1"/>
      <default class="ur5e_big">
        <position kp="100000" kv="500"/>
      </default>
      <default class="ur5e_small">
        <position kp="100000" kv="500"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="ur5e">
      <geom name="base_geom" type="cylinder" size="0.075 0.045" pos="0 0 0.045"/>
      <body name="shoulder_link" quat="0 0 0 1" gravcomp="1">
        <inertial pos="0 0 0.12" mass="3.7" diaginertia="0.0103 0.0103 0.00666"/>
        <joint name="shoulder_pan"/>
        <geom name="shoulder_geom" type="cylinder" size="0.06 0.06" pos="0 0 0.13"/>
        <body name="upper_arm_link" pos="0 0 0.1625" quat="0.7071067811865476 0.7071067811865476 0 0"
              gravcomp="1">
          <inertial pos="-0.2125 0 0" mass="8.393" diaginertia="0.01224 0.1325 0.1325"/>
          <joint name="shoulder_lift"/>
          <geom name="shoulder_lift_geom" type="cylinder" size="0.06 0.07" pos="0 0 0"/>
          <geom name="upper_arm_geom" type="capsule" size="0.054" fromto="0 0 0 -0.425 0 0"/>
          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <inertial pos="-0.1961 0 0" mass="2.275" diaginertia="0.00182 0.03007 0.03007"/>
            <joint name="elbow"/>
            <geom name="elbow_geom" type="cylinder" size="0.05 0.06" pos="0 0 0"/>
            <geom name="forearm_geom" type="capsule" size="0.04" fromto="0 0 0 -0.3922 0 0"/>
            <body name="wrist_1_link" pos="-0.3922 0 0" gravcomp="1">
              <inertial pos="0 0 0.1" mass="1.219" diaginertia="0.00195 0.00195 0.000975"/>
              <joint name="wrist_1"/>
              <geom name="wrist_1_geom" type="cylinder" size="0.04 0.0667" pos="0 0 0.0667"/>
              <body name="wrist_2_link" pos="0 0 0.1333" quat="0.7071067811865476 0.7071067811865476 0 0"
                    gravcomp="1">
                <inertial pos="0 0 0.08" mass="1.219" diaginertia="0.00195 0.00195 0.000975"/>
                <joint name="wrist_2"/>
                <geom name="wrist_2_geom" type="cylinder" size="0.04 0.05" pos="0 0 0.05"/>
                <body name="wrist_3_link" pos="0 0 0.0997" quat="0.7071067811865476 -0.7071067811865476 0 0"
                      gravcomp="1">
                  <inertial pos="0 0 0.08" mass="0.1879" diaginertia="0.0000847 0.0000847 0.000132"/>
                  <joint name="wrist_3"/>
                  <geom name="wrist_3_geom" type="cylinder" size="0.0375 0.01725" pos="0 0 0.08235"/>
                  <site name="flange" pos="0 0 0.0996" group="3"/>
                  <body name="suction" pos="0 0 0.0996" gravcomp="1">
                    <inertial pos="0 0 0.05" mass="0.1" diaginertia="0.000054 0.000054 0.0000018"/>
                    <geom name="suction_body" type="cylinder" size="0.006 0.04" pos="0 0 0.04"
                          rgba="0.2 0.2 0.2 1"/>
                    <geom name="suction_cup" type="box" size="0.0075 0.0075 0.01" pos="0 0 0.09"
                          contype="1" conaffinity="1" rgba="0.1 0.1 0.1 1"/>
                    <site name="suction_tip" pos="0 0 0.1" group="3"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="ur5e_big"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="ur5e_big"/>
    <position name="elbow" joint="elbow" class="ur5e_big"/>
    <position name="wrist_1" joint="wrist_1" class="ur5e_small"/>
    <position name="wrist_2" joint="wrist_2" class="ur5e_small"/>
    <position name="wrist_3" joint="wrist_3" class="ur5e_small"/>
  </actuator>

  <keyframe>
    <key name="home"
         qpos="-0.7295040719 -2.4443269847 2.1488761914 -1.2753455334 -1.5707963268 -2.3003003986"
         ctrl="-0.7295040719 -2.4443269847 2.1488761914 -1.2753455334 -1.5707963268 -2.3003003986"/>
  </keyframe>
</mujoco>
