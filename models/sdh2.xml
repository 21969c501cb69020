<!--
  Schunk SDH2-like 3-finger hand (left arm), written for this project from the SDH2 public
  dimensions (see models/README.md).  Unprefixed names: common/cell.py attaches it with the side
  prefix onto the arm's hand mount.

  Hand base frame = the FT sensor's tool face, z away from the arm.  Hand frame site
  `hand_frame`: palm centre on the palm surface, z out of the palm (grasp direction), x along
  the palm's long axis, from the thumb F2 toward the F1/F3 pair.
  Fingers on a 0.038 m radius (SDH numbering): F2 the fixed thumb at -x, closing toward +x; F1
  (+y) and F3 (-y) close toward -x at rotation 0 and turn about their own axes by the rotation
  angle (one DOF 0..90 deg, F3 follows F1 by a joint equality): 0 deg F1/F3 parallel opposing
  the thumb, 60 deg tripod, 90 deg F1 and F3 opposed.
  Per finger two actuated joints: proximal 0.0865 m and distal 0.0685 m, both -90..90 deg
  (positive closes).  7 DOF, mass 1.95 kg.
  Taxels: a 4 x 3 grid of `touch` box sites tiling each distal link's whole inner face (rows
  along the finger from the distal joint toward the tip, 18.25 mm pitch, from 1.25 mm before the
  face's joint end to 3.25 mm past the tip; columns across, 9 mm pitch, 1.5 mm past each side;
  3 mm deep into the link and out of it), abutting without overlap.  See the taxel class below.
  Like the real SDH2 (a tactile pad on every phalanx), each proximal link carries a 4 x 3 grid
  too (`ptaxel` class, pad frame `{finger}_prox_pad`), rows 4..7 of the finger's grid, from the
  proximal joint toward the distal one: a grasp resting on the proximal links (the pinch of an
  object wider than the fingertips reach around) is felt.  The sim publishes each finger's
  8 x 3 grid as one pad.
-->
<mujoco model="sdh2">
  <compiler angle="degree" autolimits="true"/>

  <!-- finger actuators are heavily damped (kv/kp about 0.25 s) so a step reference moves a
       joint in about a second, like the real hand, instead of slamming it -->
  <default>
    <default class="sdh">
      <joint type="hinge" axis="0 1 0" damping="0.03" armature="0.002"/>
      <geom contype="1" conaffinity="1" rgba="0.55 0.56 0.6 1"/>
      <default class="sdh_rot">
        <joint range="0 90" armature="0.004" damping="0.05"/>
        <position kp="8" kv="2" forcerange="-1.5 1.5" inheritrange="1"/>
      </default>
      <default class="sdh_prox">
        <joint range="-90 90"/>
        <position kp="12" kv="3" forcerange="-2.1 2.1" inheritrange="1"/>
      </default>
      <default class="sdh_dist">
        <joint range="-90 90"/>
        <position kp="8" kv="2" forcerange="-1.4 1.4" inheritrange="1"/>
      </default>
      <default class="sdh_link">
        <geom condim="3" friction="0.8 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
      </default>
      <default class="sdh_tip">
        <!-- fingertips: torsional friction (condim 4) for stable pinches -->
        <geom condim="4" friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"
              rgba="0.2 0.2 0.22 1"/>
      </default>
      <!-- A touch sensor counts a contact of its body when the ray from the contact point along
           the normal, out of the body, meets its site: the boxes reach past the pad's edges (a
           cylinder lying across the pad touches it only there: MuJoCo puts the points of that
           line contact at the pad's sides) and 3 mm down the tip and side faces.  A contact
           exactly on a face shared by two boxes counts in both: the rows are offset (margins
           1.25 / 3.25 mm) so that no boundary lies at the face centre or the pad frame origin. -->
      <default class="taxel">
        <site type="box" size="0.0030 0.004500 0.009125" rgba="0.1 0.5 0.9 0.6" group="4"/>
      </default>
      <!-- proximal taxels: the same scheme on the proximal link's inner face (86.5 mm long, 24 mm
           wide): 4 rows of 22.75 mm from 1.25 mm before the proximal joint end to 3.25 mm past the
           distal joint end, 3 columns of 9 mm -->
      <default class="ptaxel">
        <site type="box" size="0.0030 0.004500 0.011375" rgba="0.1 0.5 0.9 0.6" group="4"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="hand_base" childclass="sdh">
      <inertial pos="0 0 0.045" mass="1.2" diaginertia="0.00156 0.00156 0.0015"/>
      <geom name="palm" class="sdh_link" type="cylinder" size="0.05 0.045" pos="0 0 0.045"/>
      <site name="hand_frame" pos="0 0 0.09" size="0.004" group="5"/>
      <body name="f1" pos="0.019 0.032909 0.09" quat="0 0 0 1">
        <joint name="hand_rot" class="sdh_rot" axis="0 0 1"/>
        <geom name="f1_knuckle" class="sdh_link" type="cylinder" size="0.015 0.01" pos="0 0 0.01" mass="0.06"/>
        <body name="f1_prox" pos="0 0 0.02">
          <joint name="hand_f1_prox" class="sdh_prox"/>
          <geom name="f1_prox_geom" class="sdh_link" type="box" size="0.01 0.012 0.04325" pos="0 0 0.04325" mass="0.12"/>
          <!-- proximal tactile pad on the inner face, rows 4..7 of the finger's grid -->
          <site name="f1_prox_pad" pos="0.010 0 0.045" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
          <site name="f1_tx_4_0" class="ptaxel" pos="0.0100 0.0090 0.010125"/>
          <site name="f1_tx_4_1" class="ptaxel" pos="0.0100 0.0000 0.010125"/>
          <site name="f1_tx_4_2" class="ptaxel" pos="0.0100 -0.0090 0.010125"/>
          <site name="f1_tx_5_0" class="ptaxel" pos="0.0100 0.0090 0.032875"/>
          <site name="f1_tx_5_1" class="ptaxel" pos="0.0100 0.0000 0.032875"/>
          <site name="f1_tx_5_2" class="ptaxel" pos="0.0100 -0.0090 0.032875"/>
          <site name="f1_tx_6_0" class="ptaxel" pos="0.0100 0.0090 0.055625"/>
          <site name="f1_tx_6_1" class="ptaxel" pos="0.0100 0.0000 0.055625"/>
          <site name="f1_tx_6_2" class="ptaxel" pos="0.0100 -0.0090 0.055625"/>
          <site name="f1_tx_7_0" class="ptaxel" pos="0.0100 0.0090 0.078375"/>
          <site name="f1_tx_7_1" class="ptaxel" pos="0.0100 0.0000 0.078375"/>
          <site name="f1_tx_7_2" class="ptaxel" pos="0.0100 -0.0090 0.078375"/>
          <body name="f1_dist" pos="0 0 0.0865">
            <joint name="hand_f1_dist" class="sdh_dist"/>
            <geom name="f1_dist_geom" class="sdh_tip" type="box" size="0.008 0.012 0.03425" pos="0 0 0.03425" mass="0.07"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f1_pad" pos="0.008 0 0.038" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f1_tx_0_0" class="taxel" pos="0.0080 0.0090 0.007875"/>
            <site name="f1_tx_0_1" class="taxel" pos="0.0080 0.0000 0.007875"/>
            <site name="f1_tx_0_2" class="taxel" pos="0.0080 -0.0090 0.007875"/>
            <site name="f1_tx_1_0" class="taxel" pos="0.0080 0.0090 0.026125"/>
            <site name="f1_tx_1_1" class="taxel" pos="0.0080 0.0000 0.026125"/>
            <site name="f1_tx_1_2" class="taxel" pos="0.0080 -0.0090 0.026125"/>
            <site name="f1_tx_2_0" class="taxel" pos="0.0080 0.0090 0.044375"/>
            <site name="f1_tx_2_1" class="taxel" pos="0.0080 0.0000 0.044375"/>
            <site name="f1_tx_2_2" class="taxel" pos="0.0080 -0.0090 0.044375"/>
            <site name="f1_tx_3_0" class="taxel" pos="0.0080 0.0090 0.062625"/>
            <site name="f1_tx_3_1" class="taxel" pos="0.0080 0.0000 0.062625"/>
            <site name="f1_tx_3_2" class="taxel" pos="0.0080 -0.0090 0.062625"/>
          </body>
        </body>
      </body>
      <body name="f2" pos="-0.038 0 0.09" quat="1 0 0 0">
        <geom name="f2_knuckle" class="sdh_link" type="cylinder" size="0.015 0.01" pos="0 0 0.01" mass="0.06"/>
        <body name="f2_prox" pos="0 0 0.02">
          <joint name="hand_f2_prox" class="sdh_prox"/>
          <geom name="f2_prox_geom" class="sdh_link" type="box" size="0.01 0.012 0.04325" pos="0 0 0.04325" mass="0.12"/>
          <!-- proximal tactile pad on the inner face, rows 4..7 of the finger's grid -->
          <site name="f2_prox_pad" pos="0.010 0 0.045" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
          <site name="f2_tx_4_0" class="ptaxel" pos="0.0100 0.0090 0.010125"/>
          <site name="f2_tx_4_1" class="ptaxel" pos="0.0100 0.0000 0.010125"/>
          <site name="f2_tx_4_2" class="ptaxel" pos="0.0100 -0.0090 0.010125"/>
          <site name="f2_tx_5_0" class="ptaxel" pos="0.0100 0.0090 0.032875"/>
          <site name="f2_tx_5_1" class="ptaxel" pos="0.0100 0.0000 0.032875"/>
          <site name="f2_tx_5_2" class="ptaxel" pos="0.0100 -0.0090 0.032875"/>
          <site name="f2_tx_6_0" class="ptaxel" pos="0.0100 0.0090 0.055625"/>
          <site name="f2_tx_6_1" class="ptaxel" pos="0.0100 0.0000 0.055625"/>
          <site name="f2_tx_6_2" class="ptaxel" pos="0.0100 -0.0090 0.055625"/>
          <site name="f2_tx_7_0" class="ptaxel" pos="0.0100 0.0090 0.078375"/>
          <site name="f2_tx_7_1" class="ptaxel" pos="0.0100 0.0000 0.078375"/>
          <site name="f2_tx_7_2" class="ptaxel" pos="0.0100 -0.0090 0.078375"/>
          <body name="f2_dist" pos="0 0 0.0865">
            <joint name="hand_f2_dist" class="sdh_dist"/>
            <geom name="f2_dist_geom" class="sdh_tip" type="box" size="0.008 0.012 0.03425" pos="0 0 0.03425" mass="0.07"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f2_pad" pos="0.008 0 0.038" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f2_tx_0_0" class="taxel" pos="0.0080 0.0090 0.007875"/>
            <site name="f2_tx_0_1" class="taxel" pos="0.0080 0.0000 0.007875"/>
            <site name="f2_tx_0_2" class="taxel" pos="0.0080 -0.0090 0.007875"/>
            <site name="f2_tx_1_0" class="taxel" pos="0.0080 0.0090 0.026125"/>
            <site name="f2_tx_1_1" class="taxel" pos="0.0080 0.0000 0.026125"/>
            <site name="f2_tx_1_2" class="taxel" pos="0.0080 -0.0090 0.026125"/>
            <site name="f2_tx_2_0" class="taxel" pos="0.0080 0.0090 0.044375"/>
            <site name="f2_tx_2_1" class="taxel" pos="0.0080 0.0000 0.044375"/>
            <site name="f2_tx_2_2" class="taxel" pos="0.0080 -0.0090 0.044375"/>
            <site name="f2_tx_3_0" class="taxel" pos="0.0080 0.0090 0.062625"/>
            <site name="f2_tx_3_1" class="taxel" pos="0.0080 0.0000 0.062625"/>
            <site name="f2_tx_3_2" class="taxel" pos="0.0080 -0.0090 0.062625"/>
          </body>
        </body>
      </body>
      <body name="f3" pos="0.019 -0.032909 0.09" quat="0 0 0 1">
        <joint name="hand_rot_f3" class="sdh_rot" axis="0 0 -1"/>
        <geom name="f3_knuckle" class="sdh_link" type="cylinder" size="0.015 0.01" pos="0 0 0.01" mass="0.06"/>
        <body name="f3_prox" pos="0 0 0.02">
          <joint name="hand_f3_prox" class="sdh_prox"/>
          <geom name="f3_prox_geom" class="sdh_link" type="box" size="0.01 0.012 0.04325" pos="0 0 0.04325" mass="0.12"/>
          <!-- proximal tactile pad on the inner face, rows 4..7 of the finger's grid -->
          <site name="f3_prox_pad" pos="0.010 0 0.045" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
          <site name="f3_tx_4_0" class="ptaxel" pos="0.0100 0.0090 0.010125"/>
          <site name="f3_tx_4_1" class="ptaxel" pos="0.0100 0.0000 0.010125"/>
          <site name="f3_tx_4_2" class="ptaxel" pos="0.0100 -0.0090 0.010125"/>
          <site name="f3_tx_5_0" class="ptaxel" pos="0.0100 0.0090 0.032875"/>
          <site name="f3_tx_5_1" class="ptaxel" pos="0.0100 0.0000 0.032875"/>
          <site name="f3_tx_5_2" class="ptaxel" pos="0.0100 -0.0090 0.032875"/>
          <site name="f3_tx_6_0" class="ptaxel" pos="0.0100 0.0090 0.055625"/>
          <site name="f3_tx_6_1" class="ptaxel" pos="0.0100 0.0000 0.055625"/>
          <site name="f3_tx_6_2" class="ptaxel" pos="0.0100 -0.0090 0.055625"/>
          <site name="f3_tx_7_0" class="ptaxel" pos="0.0100 0.0090 0.078375"/>
          <site name="f3_tx_7_1" class="ptaxel" pos="0.0100 0.0000 0.078375"/>
          <site name="f3_tx_7_2" class="ptaxel" pos="0.0100 -0.0090 0.078375"/>
          <body name="f3_dist" pos="0 0 0.0865">
            <joint name="hand_f3_dist" class="sdh_dist"/>
            <geom name="f3_dist_geom" class="sdh_tip" type="box" size="0.008 0.012 0.03425" pos="0 0 0.03425" mass="0.07"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f3_pad" pos="0.008 0 0.038" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f3_tx_0_0" class="taxel" pos="0.0080 0.0090 0.007875"/>
            <site name="f3_tx_0_1" class="taxel" pos="0.0080 0.0000 0.007875"/>
            <site name="f3_tx_0_2" class="taxel" pos="0.0080 -0.0090 0.007875"/>
            <site name="f3_tx_1_0" class="taxel" pos="0.0080 0.0090 0.026125"/>
            <site name="f3_tx_1_1" class="taxel" pos="0.0080 0.0000 0.026125"/>
            <site name="f3_tx_1_2" class="taxel" pos="0.0080 -0.0090 0.026125"/>
            <site name="f3_tx_2_0" class="taxel" pos="0.0080 0.0090 0.044375"/>
            <site name="f3_tx_2_1" class="taxel" pos="0.0080 0.0000 0.044375"/>
            <site name="f3_tx_2_2" class="taxel" pos="0.0080 -0.0090 0.044375"/>
            <site name="f3_tx_3_0" class="taxel" pos="0.0080 0.0090 0.062625"/>
            <site name="f3_tx_3_1" class="taxel" pos="0.0080 0.0000 0.062625"/>
            <site name="f3_tx_3_2" class="taxel" pos="0.0080 -0.0090 0.062625"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- a closed finger folds over the palm; its proximal link would otherwise jam on it -->
    <exclude body1="hand_base" body2="f1_prox"/>
    <exclude body1="hand_base" body2="f2_prox"/>
    <exclude body1="hand_base" body2="f3_prox"/>
  </contact>

  <equality>
    <joint name="rot_coupling" joint1="hand_rot_f3" joint2="hand_rot" polycoef="0 1 0 0 0" solref="0.004 1"/>
  </equality>

  <actuator>
    <position name="hand_rot_act" class="sdh_rot" joint="hand_rot"/>
    <position name="hand_f1_prox_act" class="sdh_prox" joint="hand_f1_prox"/>
    <position name="hand_f1_dist_act" class="sdh_dist" joint="hand_f1_dist"/>
    <position name="hand_f2_prox_act" class="sdh_prox" joint="hand_f2_prox"/>
    <position name="hand_f2_dist_act" class="sdh_dist" joint="hand_f2_dist"/>
    <position name="hand_f3_prox_act" class="sdh_prox" joint="hand_f3_prox"/>
    <position name="hand_f3_dist_act" class="sdh_dist" joint="hand_f3_dist"/>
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
    <touch name="f1_tx_4_0" site="f1_tx_4_0"/>
    <touch name="f1_tx_4_1" site="f1_tx_4_1"/>
    <touch name="f1_tx_4_2" site="f1_tx_4_2"/>
    <touch name="f1_tx_5_0" site="f1_tx_5_0"/>
    <touch name="f1_tx_5_1" site="f1_tx_5_1"/>
    <touch name="f1_tx_5_2" site="f1_tx_5_2"/>
    <touch name="f1_tx_6_0" site="f1_tx_6_0"/>
    <touch name="f1_tx_6_1" site="f1_tx_6_1"/>
    <touch name="f1_tx_6_2" site="f1_tx_6_2"/>
    <touch name="f1_tx_7_0" site="f1_tx_7_0"/>
    <touch name="f1_tx_7_1" site="f1_tx_7_1"/>
    <touch name="f1_tx_7_2" site="f1_tx_7_2"/>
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
    <touch name="f2_tx_4_0" site="f2_tx_4_0"/>
    <touch name="f2_tx_4_1" site="f2_tx_4_1"/>
    <touch name="f2_tx_4_2" site="f2_tx_4_2"/>
    <touch name="f2_tx_5_0" site="f2_tx_5_0"/>
    <touch name="f2_tx_5_1" site="f2_tx_5_1"/>
    <touch name="f2_tx_5_2" site="f2_tx_5_2"/>
    <touch name="f2_tx_6_0" site="f2_tx_6_0"/>
    <touch name="f2_tx_6_1" site="f2_tx_6_1"/>
    <touch name="f2_tx_6_2" site="f2_tx_6_2"/>
    <touch name="f2_tx_7_0" site="f2_tx_7_0"/>
    <touch name="f2_tx_7_1" site="f2_tx_7_1"/>
    <touch name="f2_tx_7_2" site="f2_tx_7_2"/>
    <touch name="f3_tx_0_0" site="f3_tx_0_0"/>
    <touch name="f3_tx_0_1" site="f3_tx_0_1"/>
    <touch name="f3_tx_0_2" site="f3_tx_0_2"/>
    <touch name="f3_tx_1_0" site="f3_tx_1_0"/>
    <touch name="f3_tx_1_1" site="f3_tx_1_1"/>
    <touch name="f3_tx_1_2" site="f3_tx_1_2"/>
    <touch name="f3_tx_2_0" site="f3_tx_2_0"/>
    <touch name="f3_tx_2_1" site="f3_tx_2_1"/>
    <touch name="f3_tx_2_2" site="f3_tx_2_2"/>
    <touch name="f3_tx_3_0" site="f3_tx_3_0"/>
    <touch name="f3_tx_3_1" site="f3_tx_3_1"/>
    <touch name="f3_tx_3_2" site="f3_tx_3_2"/>
    <touch name="f3_tx_4_0" site="f3_tx_4_0"/>
    <touch name="f3_tx_4_1" site="f3_tx_4_1"/>
    <touch name="f3_tx_4_2" site="f3_tx_4_2"/>
    <touch name="f3_tx_5_0" site="f3_tx_5_0"/>
    <touch name="f3_tx_5_1" site="f3_tx_5_1"/>
    <touch name="f3_tx_5_2" site="f3_tx_5_2"/>
    <touch name="f3_tx_6_0" site="f3_tx_6_0"/>
    <touch name="f3_tx_6_1" site="f3_tx_6_1"/>
    <touch name="f3_tx_6_2" site="f3_tx_6_2"/>
    <touch name="f3_tx_7_0" site="f3_tx_7_0"/>
    <touch name="f3_tx_7_1" site="f3_tx_7_1"/>
    <touch name="f3_tx_7_2" site="f3_tx_7_2"/>
  </sensor>
</mujoco>
