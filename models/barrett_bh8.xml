<!--
  Barrett BH8-like 3-finger hand (right arm), written for this project from the BH8-282 public
  dimensions (see models/README.md).  Unprefixed names: common/cell.py attaches it with the side
  prefix onto the arm's hand mount.

  Hand base frame = the FT sensor's tool face, z away from the arm.  Hand frame site
  `hand_frame`: palm centre on the palm surface, z out of the palm (grasp direction), x along
  the palm's long axis, from F3 toward the F1/F2 pair.
  F1 and F2 turn about spread axes at (0, +-0.025) on the palm surface (0.025 m from the palm
  centre); each knuckle's 0.05 m arm carries the finger's proximal joint outward, to (0.05, +-0.025)
  at spread 0; F3 is fixed, its proximal joint at (-0.05, 0).  So the open hand spans 0.1 m between
  F3 and F1/F2, and the fingers (0.02 m wide) pass beside each other.  F3 closes toward +x; F1
  and F2 close toward -x at spread 0 and turn about the palm normal by the spread angle (one DOF,
  F2 follows F1 by a joint equality): 0 deg F1/F2 side by side opposing F3 (cylindrical, hook),
  60 deg the three fingers about evenly spaced (spherical), 90 deg F1 and F2 opposed (pinch),
  180 deg all three side by side closing the same way.
  Per finger: proximal 0.070 m (0..140 deg, actuated), distal 0.058 m coupled to the proximal
  by a joint equality (q_dist = q_prox / 3).  Mass 1.2 kg.
  Taxels: a 4 x 3 grid of `touch` box sites tiling each distal link's whole inner face (rows
  along the finger from the distal joint toward the tip, 15.5 mm pitch, from 1 mm before the
  face's joint end to 3 mm past the tip; columns across, 7.5 mm pitch, 1.25 mm past each side;
  3 mm deep into the link and out of it), abutting without overlap.  See the taxel class below.
-->
<mujoco model="barrett_bh8">
  <compiler angle="degree" autolimits="true"/>

  <!-- finger actuators are heavily damped (kv/kp about 0.3 s) so a step reference closes a
       finger in about a second, like the real hand, instead of slamming it -->
  <default>
    <default class="bh">
      <joint type="hinge" axis="0 1 0" damping="0.02" armature="0.002"/>
      <geom contype="1" conaffinity="1" rgba="0.2 0.2 0.22 1"/>
      <default class="bh_spread">
        <joint range="0 180" armature="0.004" damping="0.05"/>
        <position kp="5" kv="1.5" forcerange="-1 1" inheritrange="1"/>
      </default>
      <default class="bh_prox">
        <joint range="0 140"/>
        <position kp="10" kv="2.5" forcerange="-2 2" inheritrange="1"/>
      </default>
      <default class="bh_dist">
        <joint range="0 48"/>
      </default>
      <default class="bh_link">
        <geom condim="3" friction="0.8 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
      </default>
      <default class="bh_tip">
        <!-- fingertips: torsional friction (condim 4) for stable pinches -->
        <geom condim="4" friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"
              rgba="0.15 0.15 0.17 1"/>
      </default>
      <!-- A touch sensor counts a contact of its body when the ray from the contact point along
           the normal, out of the body, meets its site: the boxes reach past the pad's edges (a
           cylinder lying across the pad touches it only there: MuJoCo puts the points of that
           line contact at the pad's sides) and 3 mm down the tip and side faces.  A contact
           exactly on a face shared by two boxes counts in both: the rows are offset (margins
           1 / 3 mm) so that no boundary lies at the face centre or the pad frame origin. -->
      <default class="taxel">
        <site type="box" size="0.0030 0.003750 0.007750" rgba="0.1 0.5 0.9 0.6" group="4"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="hand_base" childclass="bh">
      <inertial pos="0 0 0.04" mass="0.73" diaginertia="0.00076 0.00076 0.00074"/>
      <geom name="palm" class="bh_link" type="cylinder" size="0.045 0.04" pos="0 0 0.04" rgba="0.7 0.7 0.72 1"/>
      <site name="hand_frame" pos="0 0 0.08" size="0.004" group="5"/>
      <body name="f1" pos="0 0.025 0.08" quat="0 0 0 1">
        <joint name="hand_spread" class="bh_spread" axis="0 0 1"/>
        <geom name="f1_knuckle" class="bh_link" type="box" size="0.03 0.01 0.008" pos="-0.025 0 0.008" mass="0.04"/>
        <body name="f1_prox" pos="-0.05 0 0.016">
          <joint name="hand_f1_prox" class="bh_prox"/>
          <geom name="f1_prox_geom" class="bh_link" type="box" size="0.009 0.01 0.035" pos="0 0 0.035" mass="0.08"/>
          <body name="f1_dist" pos="0 0 0.07">
            <joint name="hand_f1_dist" class="bh_dist"/>
            <geom name="f1_dist_geom" class="bh_tip" type="box" size="0.007 0.01 0.029" pos="0 0 0.029" mass="0.05"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f1_pad" pos="0.007 0 0.032" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f1_tx_0_0" class="taxel" pos="0.0070 0.0075 0.006750"/>
            <site name="f1_tx_0_1" class="taxel" pos="0.0070 0.0000 0.006750"/>
            <site name="f1_tx_0_2" class="taxel" pos="0.0070 -0.0075 0.006750"/>
            <site name="f1_tx_1_0" class="taxel" pos="0.0070 0.0075 0.022250"/>
            <site name="f1_tx_1_1" class="taxel" pos="0.0070 0.0000 0.022250"/>
            <site name="f1_tx_1_2" class="taxel" pos="0.0070 -0.0075 0.022250"/>
            <site name="f1_tx_2_0" class="taxel" pos="0.0070 0.0075 0.037750"/>
            <site name="f1_tx_2_1" class="taxel" pos="0.0070 0.0000 0.037750"/>
            <site name="f1_tx_2_2" class="taxel" pos="0.0070 -0.0075 0.037750"/>
            <site name="f1_tx_3_0" class="taxel" pos="0.0070 0.0075 0.053250"/>
            <site name="f1_tx_3_1" class="taxel" pos="0.0070 0.0000 0.053250"/>
            <site name="f1_tx_3_2" class="taxel" pos="0.0070 -0.0075 0.053250"/>
          </body>
        </body>
      </body>
      <body name="f2" pos="0 -0.025 0.08" quat="0 0 0 1">
        <joint name="hand_spread_f2" class="bh_spread" axis="0 0 -1"/>
        <geom name="f2_knuckle" class="bh_link" type="box" size="0.03 0.01 0.008" pos="-0.025 0 0.008" mass="0.04"/>
        <body name="f2_prox" pos="-0.05 0 0.016">
          <joint name="hand_f2_prox" class="bh_prox"/>
          <geom name="f2_prox_geom" class="bh_link" type="box" size="0.009 0.01 0.035" pos="0 0 0.035" mass="0.08"/>
          <body name="f2_dist" pos="0 0 0.07">
            <joint name="hand_f2_dist" class="bh_dist"/>
            <geom name="f2_dist_geom" class="bh_tip" type="box" size="0.007 0.01 0.029" pos="0 0 0.029" mass="0.05"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f2_pad" pos="0.007 0 0.032" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f2_tx_0_0" class="taxel" pos="0.0070 0.0075 0.006750"/>
            <site name="f2_tx_0_1" class="taxel" pos="0.0070 0.0000 0.006750"/>
            <site name="f2_tx_0_2" class="taxel" pos="0.0070 -0.0075 0.006750"/>
            <site name="f2_tx_1_0" class="taxel" pos="0.0070 0.0075 0.022250"/>
            <site name="f2_tx_1_1" class="taxel" pos="0.0070 0.0000 0.022250"/>
            <site name="f2_tx_1_2" class="taxel" pos="0.0070 -0.0075 0.022250"/>
            <site name="f2_tx_2_0" class="taxel" pos="0.0070 0.0075 0.037750"/>
            <site name="f2_tx_2_1" class="taxel" pos="0.0070 0.0000 0.037750"/>
            <site name="f2_tx_2_2" class="taxel" pos="0.0070 -0.0075 0.037750"/>
            <site name="f2_tx_3_0" class="taxel" pos="0.0070 0.0075 0.053250"/>
            <site name="f2_tx_3_1" class="taxel" pos="0.0070 0.0000 0.053250"/>
            <site name="f2_tx_3_2" class="taxel" pos="0.0070 -0.0075 0.053250"/>
          </body>
        </body>
      </body>
      <body name="f3" pos="-0.05 0 0.08" quat="1 0 0 0">
        <geom name="f3_knuckle" class="bh_link" type="box" size="0.012 0.01 0.008" pos="0 0 0.008" mass="0.04"/>
        <body name="f3_prox" pos="0 0 0.016">
          <joint name="hand_f3_prox" class="bh_prox"/>
          <geom name="f3_prox_geom" class="bh_link" type="box" size="0.009 0.01 0.035" pos="0 0 0.035" mass="0.08"/>
          <body name="f3_dist" pos="0 0 0.07">
            <joint name="hand_f3_dist" class="bh_dist"/>
            <geom name="f3_dist_geom" class="bh_tip" type="box" size="0.007 0.01 0.029" pos="0 0 0.029" mass="0.05"/>
            <!-- tactile pad on the inner face: x along the finger (toward the tip), z out of the pad -->
            <site name="f3_pad" pos="0.007 0 0.032" quat="0 0.70710678 0 0.70710678" size="0.002" group="5"/>
            <site name="f3_tx_0_0" class="taxel" pos="0.0070 0.0075 0.006750"/>
            <site name="f3_tx_0_1" class="taxel" pos="0.0070 0.0000 0.006750"/>
            <site name="f3_tx_0_2" class="taxel" pos="0.0070 -0.0075 0.006750"/>
            <site name="f3_tx_1_0" class="taxel" pos="0.0070 0.0075 0.022250"/>
            <site name="f3_tx_1_1" class="taxel" pos="0.0070 0.0000 0.022250"/>
            <site name="f3_tx_1_2" class="taxel" pos="0.0070 -0.0075 0.022250"/>
            <site name="f3_tx_2_0" class="taxel" pos="0.0070 0.0075 0.037750"/>
            <site name="f3_tx_2_1" class="taxel" pos="0.0070 0.0000 0.037750"/>
            <site name="f3_tx_2_2" class="taxel" pos="0.0070 -0.0075 0.037750"/>
            <site name="f3_tx_3_0" class="taxel" pos="0.0070 0.0075 0.053250"/>
            <site name="f3_tx_3_1" class="taxel" pos="0.0070 0.0000 0.053250"/>
            <site name="f3_tx_3_2" class="taxel" pos="0.0070 -0.0075 0.053250"/>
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
    <joint name="spread_coupling" joint1="hand_spread_f2" joint2="hand_spread" polycoef="0 1 0 0 0"
           solref="0.004 1"/>
    <joint name="f1_coupling" joint1="hand_f1_dist" joint2="hand_f1_prox" polycoef="0 0.333333 0 0 0"
           solref="0.004 1"/>
    <joint name="f2_coupling" joint1="hand_f2_dist" joint2="hand_f2_prox" polycoef="0 0.333333 0 0 0"
           solref="0.004 1"/>
    <joint name="f3_coupling" joint1="hand_f3_dist" joint2="hand_f3_prox" polycoef="0 0.333333 0 0 0"
           solref="0.004 1"/>
  </equality>

  <actuator>
    <position name="hand_spread_act" class="bh_spread" joint="hand_spread"/>
    <position name="hand_f1_prox_act" class="bh_prox" joint="hand_f1_prox"/>
    <position name="hand_f2_prox_act" class="bh_prox" joint="hand_f2_prox"/>
    <position name="hand_f3_prox_act" class="bh_prox" joint="hand_f3_prox"/>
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
  </sensor>
</mujoco>
