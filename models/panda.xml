<!--
  The Panda cell: one Franka Emika Panda on a pedestal in front of the torso cell's table, with a
  parallel-jaw gripper, a wrist force-torque sensor, and the torso cell's head RGB-D camera and
  lights at the same place (on a camera mast where the torso's head would be).  No objects (a
  scenario adds them): the table, its top and its reach are those of torso.xml, so every scenario
  of models/scenarios fits both cells.

  World frame = robot base frame as in torso.xml: origin on the floor under the torso's base, z up,
  x forward toward the table, y to the left.  The one arm's side is `arm` (names `arm_*`).
  The arm is not in this file: common/cell.py builds it from example-robot-data's Panda URDF
  (common/urdf_import.py; custom text `arm_arm_urdf`) and attaches it into `arm_mount`, then
  attaches the gripper (custom text `arm_hand`) onto its `arm_hand_mount` site.  Always load the
  cell with `common.cell.build_cell("panda")`.
-->
<mujoco model="panda_cell">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="5"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <map znear="0.02" zfar="20"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.45 0.45 0.47" rgb2="0.38 0.38 0.4"
             width="256" height="256"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="6 6"/>
    <material name="table_mat" rgba="0.72 0.6 0.45 1"/>
    <material name="stand_mat" rgba="0.3 0.32 0.36 1"/>
  </asset>

  <custom>
    <!-- the arm, generated from a URDF by common/urdf_import.py (its name there) -->
    <text name="arm_arm_urdf" data="panda"/>
    <text name="arm_hand" data="parallel_gripper.xml"/>
    <!-- table top [x_min, x_max, y_min, y_max, z_top], m (as torso.xml) -->
    <numeric name="table_top" data="0.25 1.05 -0.6 0.6 0.75"/>
    <!-- the region the hand reaches with a top grasp [x_min, x_max, y_min, y_max], m (as torso.xml) -->
    <numeric name="table_reach" data="0.3 0.7 -0.25 0.25"/>
    <numeric name="head_rgbd_intrinsics" data="640 480 609.2755 609.2755 319.5 239.5"/>
    <!-- initial configuration (rad): the hand pointing down (x forward) 0.25 m above the table at
         (0.45, -0.3), right of table_reach -->
    <numeric name="arm_home_q" data="-0.189 0.244 -0.365 -2.061 0.114 2.286 0.167"/>
  </custom>

  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor_mat"/>
    <light name="key" pos="0.6 -0.8 2.6" dir="0 0.4 -1" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <light name="fill" pos="0.4 0.8 2.4" dir="0 -0.3 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>

    <!-- camera mast: the head RGB-D camera at the torso head's pose -->
    <body name="mast">
      <geom name="mast_base" type="box" size="0.15 0.15 0.02" pos="-0.4 0 0.02" material="stand_mat"/>
      <geom name="mast_pole" type="cylinder" size="0.03 1.03" pos="-0.4 0 1.06" material="stand_mat"/>
      <geom name="mast_arm" type="box" size="0.2 0.02 0.02" pos="-0.2 0 2.08" material="stand_mat"/>
      <body name="head" pos="0.0 0 2.1">
        <geom name="head_geom" type="box" size="0.07 0.14 0.05" material="stand_mat"/>
        <camera name="head_rgbd" pos="0.09 0 0.02" xyaxes="0 -1 0 0.958 0 0.2867" fovy="43"
                resolution="640 480"/>
      </body>
    </body>

    <!-- the pedestal: the Panda's base (panda_link0) on its top, at the table's height, 0.3 m behind the
         table's edge: top grasps (hand z down) 0.12 m and 0.25 m above the table reach all of
         table_reach on a 5 cm grid at yaw 0 and +-90 deg but one corner at one yaw ((0.3, 0.25), -90 deg) -->
    <body name="pedestal" pos="-0.05 0 0">
      <geom name="pedestal_geom" type="box" size="0.12 0.12 0.375" pos="0 0 0.375" material="stand_mat"/>
    </body>
    <body name="arm_mount" pos="-0.05 0 0.75"/>

    <!-- table: top 0.25..1.05 m in x, -0.6..0.6 m in y, surface at z = 0.75 m (as torso.xml) -->
    <body name="table" pos="0.65 0 0">
      <geom name="table_top" type="box" size="0.4 0.6 0.02" pos="0 0 0.73" material="table_mat"
            friction="0.7 0.01 0.001"/>
      <geom name="table_leg1" type="box" size="0.025 0.025 0.355" pos="0.35 0.55 0.355" material="table_mat"/>
      <geom name="table_leg2" type="box" size="0.025 0.025 0.355" pos="0.35 -0.55 0.355" material="table_mat"/>
      <geom name="table_leg3" type="box" size="0.025 0.025 0.355" pos="-0.35 0.55 0.355" material="table_mat"/>
      <geom name="table_leg4" type="box" size="0.025 0.025 0.355" pos="-0.35 -0.55 0.355" material="table_mat"/>
    </body>
  </worldbody>
</mujoco>
