<!--
  Parallel-jaw gripper (Franka-Hand-like), written for this project (see models/README.md): two
  fingers on prismatic joints, a 4 x 3 tactile pad on each inner face.  Unprefixed names:
  common/cell.py attaches it with the side prefix onto the arm's hand mount.

  Hand base frame = the FT sensor's tool face, z away from the arm.  Hand frame site `hand_frame`:
  the palm centre on the palm surface (0.0584 m above the base, the Franka Hand's finger-joint
  origin), z out of the palm (grasp direction), x along the fingers' travel, toward F1.
  F1 at +x, F2 at -x (its body turned 180 deg about z): each finger's joint `hand_<f>_slide`
  is its inner face's distance from the centre, 0 (closed, the faces meet) .. 0.04 m (open:
  0.08 m between the faces), positive away from the centre, like the URDF's panda_finger_joint1/2;
  the model's reference configuration (joint `ref`) is the open hand.
  One position actuator per finger, 70 N force limit each (the Franka Hand's continuous grasp force).
  Fingers 54 mm long past the palm; their mutual contact is excluded (an empty close ends with the
  faces together, read by nobody).
  Taxels: a 4 x 3 grid of `touch` box sites on each finger's inner face, rows along the finger from
  the palm end toward the tip (11 mm pitch, from 13 mm past the palm to 3 mm past the tip), columns
  across (6.67 mm pitch, 1.25 mm past each side), 3 mm into the finger and 3 mm out of it.
-->
<mujoco model="parallel_gripper">
  <compiler angle="degree" autolimits="true"/>

  <default>
    <default class="pg">
      <geom contype="1" conaffinity="1" rgba="0.9 0.9 0.92 1"/>
      <default class="pg_slide">
        <!-- heavy actuator damping (kv/kp = 0.1 s): a step reference moves a finger in a few tenths of a second -->
        <joint type="slide" axis="1 0 0" range="0 0.04" ref="0.04" damping="0.3" armature="0.05"/>
        <position kp="1000" kv="100" forcerange="-70 70" inheritrange="1"/>
      </default>
      <default class="pg_link">
        <geom condim="3" friction="0.8 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
      </default>
      <default class="pg_tip">
        <!-- rubber finger pads: torsional friction (condim 4) for stable pinches -->
        <geom condim="4" friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"
              rgba="0.15 0.15 0.17 1"/>
      </default>
      <default class="taxel">
        <site type="box" size="0.003 0.003333 0.0055" rgba="0.1 0.5 0.9 0.6" group="4"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="hand_base" childclass="pg">
      <!-- Franka Hand housing: 0.2 m along the finger travel, 0.06 m deep -->
      <inertial pos="0 0 0.03" mass="0.73" diaginertia="0.0025 0.001 0.0017"/>
      <geom name="palm" class="pg_link" type="box" size="0.1 0.03 0.0292" pos="0 0 0.0292"/>
      <site name="hand_frame" pos="0 0 0.0584" size="0.004" group="5"/>
      <body name="f1" pos="0.04 0 0.0584" quat="1 0 0 0">
        <joint name="hand_f1_slide" class="pg_slide"/>
        <!-- the finger: 15.2 mm thick (away from the centre), 17.5 mm wide, 54 mm long; inner face at x = 0 -->
        <geom name="f1_geom" class="pg_tip" type="box" size="0.0076 0.00875 0.027" pos="0.0076 0 0.027" mass="0.02"/>
        <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad (toward
             the other finger) -->
        <site name="f1_pad" pos="0 0 0.035" quat="0.70710678 0 -0.70710678 0" size="0.002" group="5"/>
        <site name="f1_tx_0_0" class="taxel" pos="0 -0.006667 0.0185"/>
        <site name="f1_tx_0_1" class="taxel" pos="0 0.000000 0.0185"/>
        <site name="f1_tx_0_2" class="taxel" pos="0 0.006667 0.0185"/>
        <site name="f1_tx_1_0" class="taxel" pos="0 -0.006667 0.0295"/>
        <site name="f1_tx_1_1" class="taxel" pos="0 0.000000 0.0295"/>
        <site name="f1_tx_1_2" class="taxel" pos="0 0.006667 0.0295"/>
        <site name="f1_tx_2_0" class="taxel" pos="0 -0.006667 0.0405"/>
        <site name="f1_tx_2_1" class="taxel" pos="0 0.000000 0.0405"/>
        <site name="f1_tx_2_2" class="taxel" pos="0 0.006667 0.0405"/>
        <site name="f1_tx_3_0" class="taxel" pos="0 -0.006667 0.0515"/>
        <site name="f1_tx_3_1" class="taxel" pos="0 0.000000 0.0515"/>
        <site name="f1_tx_3_2" class="taxel" pos="0 0.006667 0.0515"/>
      </body>
      <body name="f2" pos="-0.04 0 0.0584" quat="0 0 0 1">
        <joint name="hand_f2_slide" class="pg_slide"/>
        <!-- the finger: 15.2 mm thick (away from the centre), 17.5 mm wide, 54 mm long; inner face at x = 0 -->
        <geom name="f2_geom" class="pg_tip" type="box" size="0.0076 0.00875 0.027" pos="0.0076 0 0.027" mass="0.02"/>
        <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad (toward
             the other finger) -->
        <site name="f2_pad" pos="0 0 0.035" quat="0.70710678 0 -0.70710678 0" size="0.002" group="5"/>
        <site name="f2_tx_0_0" class="taxel" pos="0 -0.006667 0.0185"/>
        <site name="f2_tx_0_1" class="taxel" pos="0 0.000000 0.0185"/>
        <site name="f2_tx_0_2" class="taxel" pos="0 0.006667 0.0185"/>
        <site name="f2_tx_1_0" class="taxel" pos="0 -0.006667 0.0295"/>
        <site name="f2_tx_1_1" class="taxel" pos="0 0.000000 0.0295"/>
        <site name="f2_tx_1_2" class="taxel" pos="0 0.006667 0.0295"/>
        <site name="f2_tx_2_0" class="taxel" pos="0 -0.006667 0.0405"/>
        <site name="f2_tx_2_1" class="taxel" pos="0 0.000000 0.0405"/>
        <site name="f2_tx_2_2" class="taxel" pos="0 0.006667 0.0405"/>
        <site name="f2_tx_3_0" class="taxel" pos="0 -0.006667 0.0515"/>
        <site name="f2_tx_3_1" class="taxel" pos="0 0.000000 0.0515"/>
        <site name="f2_tx_3_2" class="taxel" pos="0 0.006667 0.0515"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="f1" body2="f2"/>
  </contact>

  <actuator>
    <position name="hand_f1_slide_act" class="pg_slide" joint="hand_f1_slide"/>
    <position name="hand_f2_slide_act" class="pg_slide" joint="hand_f2_slide"/>
  </actuator>

  <sensor>
    <touch name="f1_tx_0_0" site="f1_tx_0_0"/>
    <touch name="f1_tx_0_1" site="f1_tx_0_1"/>
    <touch name="f1_tx_0_2" site="f1_tx_0_2"/>
    <touch name="f1_tx_1_0" site="f1_tx_1_0"/>
    <touch name="f1_tx_1_1" site="f1_tx_1_1"/>
    <touch name="f1_tx_1_2" site="f1_tx_1_2"/>
    <touch name="f1_tx_2_0" site="f1_tx_2_0"/>
    <touch name="f1_tx_2_1" site="f1_tx_2_1"/>
    <touch name="f1_tx_2_2" site="f1_tx_2_2"/>
    <touch name="f1_tx_3_0" site="f1_tx_3_0"/>
    <touch name="f1_tx_3_1" site="f1_tx_3_1"/>
    <touch name="f1_tx_3_2" site="f1_tx_3_2"/>
    <touch name="f2_tx_0_0" site="f2_tx_0_0"/>
    <touch name="f2_tx_0_1" site="f2_tx_0_1"/>
    <touch name="f2_tx_0_2" site="f2_tx_0_2"/>
    <touch name="f2_tx_1_0" site="f2_tx_1_0"/>
    <touch name="f2_tx_1_1" site="f2_tx_1_1"/>
    <touch name="f2_tx_1_2" site="f2_tx_1_2"/>
    <touch name="f2_tx_2_0" site="f2_tx_2_0"/>
    <touch name="f2_tx_2_1" site="f2_tx_2_1"/>
    <touch name="f2_tx_2_2" site="f2_tx_2_2"/>
    <touch name="f2_tx_3_0" site="f2_tx_3_0"/>
    <touch name="f2_tx_3_1" site="f2_tx_3_1"/>
    <touch name="f2_tx_3_2" site="f2_tx_3_2"/>
  </sensor>
</mujoco>
