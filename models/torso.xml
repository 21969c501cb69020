<!--
  The Tombatossals-like cell: a torso with two PA-10 arms mounted like shoulders, a table in
  front, the head RGB-D camera and lights.  No objects (a scenario adds them).

  World frame = robot base frame: origin at the torso base on the floor, z up, x forward
  toward the table, y to the robot's left.  The hands are attached by common/cell.py onto
  each arm's `{side}_hand_mount` site (the custom texts `{side}_hand` name their files),
  because MJCF cannot attach a model into a body of another attached model: always load the
  cell with `common.cell.build_cell()`.
-->
<mujoco model="torso">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="5"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <map znear="0.02" zfar="20"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <model name="pa10" file="pa10.xml"/>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.45 0.45 0.47" rgb2="0.38 0.38 0.4"
             width="256" height="256"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="6 6"/>
    <material name="table_mat" rgba="0.72 0.6 0.45 1"/>
    <material name="torso_mat" rgba="0.3 0.32 0.36 1"/>
  </asset>

  <custom>
    <text name="right_hand" data="barrett_bh8.xml"/>
    <text name="left_hand" data="sdh2.xml"/>
    <!-- table top [x_min, x_max, y_min, y_max, z_top], m -->
    <numeric name="table_top" data="0.25 1.05 -0.6 0.6 0.75"/>
    <!-- the region both hands reach with a top grasp [x_min, x_max, y_min, y_max], m -->
    <numeric name="table_reach" data="0.3 0.7 -0.25 0.25"/>
    <!-- head camera intrinsics [width, height, fx, fy, cx, cy] (px): fy = (height/2) / tan(fovy/2) -->
    <numeric name="head_rgbd_intrinsics" data="640 480 609.2755 609.2755 319.5 239.5"/>
    <!-- initial configurations (rad): hands pointing down 0.25 m above the table at (0.6, -+0.35),
         clear of the camera's view of table_reach; the two arms are mirror images -->
    <numeric name="right_home_q" data="-1.875 -0.764 1.547 1.557 0.764 -1.544 0.312"/>
    <numeric name="left_home_q" data="1.875 -0.764 -1.547 1.557 -0.764 -1.544 -0.312"/>
  </custom>

  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor_mat"/>
    <light name="key" pos="0.6 -0.8 2.6" dir="0 0.4 -1" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <light name="fill" pos="0.4 0.8 2.4" dir="0 -0.3 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>

    <!-- the torso: a column on a base, a chest with two shoulder brackets holding the arms
         upside down (S1 axis vertical, the arm hanging from the shoulder), and the head -->
    <body name="torso">
      <geom name="torso_base" type="box" size="0.25 0.3 0.05" pos="-0.2 0 0.05" material="torso_mat"/>
      <geom name="torso_column" type="box" size="0.1 0.12 0.75" pos="-0.2 0 0.85" material="torso_mat"/>
      <geom name="torso_chest" type="box" size="0.11 0.17 0.18" pos="-0.17 0 1.72" material="torso_mat"/>
      <geom name="torso_shoulders" type="box" size="0.11 0.3 0.04" pos="-0.04 0 1.89" material="torso_mat"/>
      <geom name="torso_neck" type="cylinder" size="0.04 0.06" pos="-0.06 0 1.99" material="torso_mat"/>
      <body name="head" pos="0.0 0 2.1">
        <geom name="head_geom" type="box" size="0.07 0.14 0.05" material="torso_mat"/>
        <!-- Kinect-like RGB-D camera on the head's face, looking down at the centre of
             table_reach (0.5, 0, 0.75): 640 x 480, fovy 43 deg -->
        <camera name="head_rgbd" pos="0.09 0 0.02" xyaxes="0 -1 0 0.958 0 0.2867" fovy="43"
                resolution="640 480"/>
      </body>
    </body>

    <!-- arm mounts: the PA-10 base flange under each shoulder bracket, base z pointing down.  The
         shoulders stand 1.1 m above the table: top grasps over all of table_reach (at any yaw, the
         hand 0.13 to 0.25 m above the table) keep the shoulder, elbow and wrist pitch 23 deg or more from their limits
         in nine of ten poses.  0.3 m lower, lifts at x = 0.4 m folded the elbow onto its limit. -->
    <body name="right_mount" pos="0.05 -0.2 1.85" quat="0 1 0 0">
      <attach model="pa10" body="base" prefix="right_"/>
    </body>
    <body name="left_mount" pos="0.05 0.2 1.85" quat="0 1 0 0">
      <attach model="pa10" body="base" prefix="left_"/>
    </body>

    <!-- table: top 0.25..1.05 m in x, -0.6..0.6 m in y, surface at z = 0.75 m -->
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
