<!--
  Mitsubishi PA-10 (7C) arm: 7 hinges S1 S2 S3 E1 E2 W1 W2, a JR3-like wrist force-torque
  sensor body and a hand mount.  Written for this project from public dimensions (see
  models/README.md); meant to be attached with a side prefix (`<attach ... prefix="right_"/>`),
  so every name here is unprefixed.

  Arm frame: z along S1 (up when mounted upright), the arm points along +z at q = 0.
  Kinematic chain (m): base->S2 0.317, S2->E1 0.450, E1->W1 0.480, W1->flange 0.070.
  Axes: S1 z, S2 y, S3 z, E1 y, E2 z, W1 y, W2 z.
  Actuation: one stiff `position` actuator per joint (ctrl = joint position reference, rad);
  the simulator integrates the driver's velocity commands into ctrl and adds the gravity and
  Coriolis feed-forward (qfrc_bias), so there is no gravcomp here.
-->
<mujoco model="pa10">
  <compiler angle="degree" autolimits="true"/>

  <custom>
    <!-- joint velocity limits S1..W2, rad/s -->
    <numeric name="vel_limits" data="1.0 1.0 2.0 2.0 6.2832 6.2832 6.2832"/>
  </custom>

  <default>
    <default class="pa10">
      <joint type="hinge" damping="2" armature="0.05"/>
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.001" group="0"
            rgba="0.92 0.92 0.9 1" solref="0.005 1" solimp="0.95 0.99 0.001"/>
      <position kv="40" inheritrange="1"/>
      <default class="pa10_big">
        <!-- S1, S2: reflected rotor inertia of the big harmonic drives -->
        <joint armature="0.4" damping="5"/>
        <position kp="20000" kv="200"/>
      </default>
      <default class="pa10_mid">
        <joint armature="0.15" damping="3"/>
        <position kp="8000" kv="80"/>
      </default>
      <default class="pa10_small">
        <joint armature="0.04" damping="1"/>
        <position kp="2000" kv="20"/>
      </default>
      <default class="pa10_dark">
        <geom rgba="0.25 0.25 0.28 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="pa10">
      <inertial pos="0 0 0.06" mass="8.0" diaginertia="0.0258 0.0258 0.0324"/>
      <geom name="base_geom" class="pa10_dark" type="cylinder" size="0.09 0.06" pos="0 0 0.06"/>

      <body name="link1" pos="0 0 0.12">
        <joint name="j1" class="pa10_big" axis="0 0 1" range="-177 177" actuatorfrcrange="-232 232"/>
        <inertial pos="0 0 0.1" mass="9.78" diaginertia="0.0666 0.0666 0.0313"/>
        <geom name="link1_column" type="cylinder" size="0.075 0.06" pos="0 0 0.065"/>
        <geom name="link1_shoulder" class="pa10_dark" type="cylinder" size="0.07 0.075" pos="0 0 0.197"
              zaxis="0 1 0"/>

        <body name="link2" pos="0 0 0.197">
          <joint name="j2" class="pa10_big" axis="0 1 0" range="-94 94" actuatorfrcrange="-232 232"/>
          <inertial pos="0 0 0.09" mass="8.41" diaginertia="0.0383 0.0383 0.0206"/>
          <geom name="link2_geom" type="capsule" size="0.06" fromto="0 0 0.09 0 0 0.17"/>

          <body name="link3" pos="0 0 0.2">
            <joint name="j3" class="pa10_mid" axis="0 0 1" range="-174 174" actuatorfrcrange="-100 100"/>
            <inertial pos="0 0 0.12" mass="3.51" diaginertia="0.0214 0.0214 0.0063"/>
            <geom name="link3_geom" type="capsule" size="0.055" fromto="0 0 0.03 0 0 0.17"/>
            <geom name="link3_elbow" class="pa10_dark" type="cylinder" size="0.06 0.065" pos="0 0 0.25"
                  zaxis="0 1 0"/>

            <body name="link4" pos="0 0 0.25">
              <joint name="j4" class="pa10_mid" axis="0 1 0" range="-137 137" actuatorfrcrange="-100 100"/>
              <inertial pos="0 0 0.08" mass="4.31" diaginertia="0.0176 0.0176 0.0065"/>
              <geom name="link4_geom" type="capsule" size="0.05" fromto="0 0 0.08 0 0 0.17"/>

              <body name="link5" pos="0 0 0.2">
                <joint name="j5" class="pa10_small" axis="0 0 1" range="-255 255" actuatorfrcrange="-30 30"/>
                <inertial pos="0 0 0.15" mass="3.45" diaginertia="0.0247 0.0247 0.0043"/>
                <!-- the forearm tube ends short of the wrist housing (a fork on the real arm): bent past
                     109 deg a longer tube met the flange, and the controllers' wrists do bend that far;
                     now W1 folds to 140 deg before the palm touches it -->
                <geom name="link5_geom" type="capsule" size="0.045" fromto="0 0 0.03 0 0 0.14"/>
                <geom name="link5_wrist" class="pa10_dark" type="cylinder" size="0.05 0.055" pos="0 0 0.28"
                      zaxis="0 1 0"/>

                <body name="link6" pos="0 0 0.28">
                  <joint name="j6" class="pa10_small" axis="0 1 0" range="-165 165" actuatorfrcrange="-30 30"/>
                  <inertial pos="0 0 0.01" mass="1.46" diaginertia="0.0015 0.0015 0.0015"/>
                  <geom name="link6_geom" type="cylinder" size="0.042 0.012" pos="0 0 0.06"/>

                  <body name="link7" pos="0 0 0.04">
                    <joint name="j7" class="pa10_small" axis="0 0 1" range="-255 255" actuatorfrcrange="-30 30"/>
                    <inertial pos="0 0 0.015" mass="0.24" diaginertia="0.000114 0.000114 0.000192"/>
                    <geom name="flange_geom" class="pa10_dark" type="cylinder" size="0.04 0.006" pos="0 0 0.024"/>
                    <site name="flange" pos="0 0 0.03" size="0.005" group="5"/>

                    <!-- JR3-like 6-axis force-torque sensor: measures at its origin, on the flange face -->
                    <body name="ft_body" pos="0 0 0.03">
                      <inertial pos="0 0 0.0175" mass="0.30" diaginertia="0.00018 0.00018 0.0003"/>
                      <geom name="ft_geom" type="cylinder" size="0.045 0.0175" pos="0 0 0.0175"
                            rgba="0.6 0.6 0.65 1"/>
                      <site name="ft_site" size="0.006" group="5"/>
                      <!-- the hand is attached here, its base frame on the sensor's tool face -->
                      <site name="hand_mount" pos="0 0 0.035" size="0.005" group="5"/>
                    </body>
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
    <position name="a1" class="pa10_big" joint="j1"/>
    <position name="a2" class="pa10_big" joint="j2"/>
    <position name="a3" class="pa10_mid" joint="j3"/>
    <position name="a4" class="pa10_mid" joint="j4"/>
    <position name="a5" class="pa10_small" joint="j5"/>
    <position name="a6" class="pa10_small" joint="j6"/>
    <position name="a7" class="pa10_small" joint="j7"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
  </sensor>
</mujoco>
