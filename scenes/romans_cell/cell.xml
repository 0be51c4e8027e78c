<!--
  The ROMANS-like sort-and-segregation cell of seed 001 §4.1: arm 1 (Viper s850 with a parallel
  gripper and a wrist RGB-D camera) at the world origin facing +x, a table in front of it with the
  four waste objects, a bin on arm 1's right-hand side (-y), and arm 2 (Viper s850 with a
  monocular camera) across the table facing arm 1.
  World frame W: +z up, metres. The table top is the plane z = 0; the arm bases stand on pedestals
  whose tops are at z = 0.
  Contact tuning: elliptic friction cones with impratio 10 and torsional friction on fingers and
  objects, so that a force-limited grasp holds by friction alone.
-->
<mujoco model="romans_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10" gravity="0 0 -9.81"/>
  <size memory="8M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
  </visual>
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" condim="4" friction="0.9 0.01 0.0005" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="static">
      <geom contype="1" conaffinity="1" condim="3" friction="0.7 0.005 0.0001"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.28 0.30 0.32" width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <include file="arm1_gripper.xml"/>
  <include file="arm2_camera.xml"/>

  <worldbody>
    <light name="key" pos="0.6 -0.6 2.2" dir="0 0.3 -1" diffuse="0.8 0.8 0.8" castshadow="true"/>
    <light name="fill" pos="-0.6 0.8 1.8" dir="0.4 -0.3 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor" class="static"/>
    <camera name="overview" pos="-0.55 -0.95 0.95" xyaxes="0.85 -0.53 0 0.3 0.48 0.82" fovy="55"/>

    <!-- pedestals of the two arms -->
    <geom name="pedestal1" class="static" type="box" size="0.14 0.14 0.375" pos="0 0 -0.375" rgba="0.35 0.36 0.4 1"/>
    <geom name="pedestal2" class="static" type="box" size="0.14 0.14 0.375" pos="1.30 0 -0.375" rgba="0.35 0.36 0.4 1"/>

    <!-- table: top at z = 0, x in [0.22, 1.02], y in [-0.82, 0.5] -->
    <geom name="table" class="static" type="box" size="0.40 0.66 0.02" pos="0.62 -0.16 -0.02" rgba="0.62 0.6 0.56 1"/>
    <geom name="table_leg1" class="static" type="box" size="0.025 0.025 0.355" pos="0.26 0.46 -0.395" rgba="0.3 0.3 0.32 1"/>
    <geom name="table_leg2" class="static" type="box" size="0.025 0.025 0.355" pos="0.98 0.46 -0.395" rgba="0.3 0.3 0.32 1"/>
    <geom name="table_leg3" class="static" type="box" size="0.025 0.025 0.355" pos="0.26 -0.78 -0.395" rgba="0.3 0.3 0.32 1"/>
    <geom name="table_leg4" class="static" type="box" size="0.025 0.025 0.355" pos="0.98 -0.78 -0.395" rgba="0.3 0.3 0.32 1"/>

    <!-- the bin on arm 1's right-hand side: inner 0.26 x 0.26 m, walls 0.12 m high -->
    <body name="bin" mocap="true" pos="0.40 -0.58 0">
      <geom name="bin_floor" class="static" type="box" size="0.14 0.14 0.005" pos="0 0 0.005" rgba="0.2 0.35 0.55 1"/>
      <geom name="bin_wall_px" class="static" type="box" size="0.005 0.14 0.06" pos="0.135 0 0.06" rgba="0.2 0.35 0.55 1"/>
      <geom name="bin_wall_nx" class="static" type="box" size="0.005 0.14 0.06" pos="-0.135 0 0.06" rgba="0.2 0.35 0.55 1"/>
      <geom name="bin_wall_py" class="static" type="box" size="0.14 0.005 0.06" pos="0 0.135 0.06" rgba="0.2 0.35 0.55 1"/>
      <geom name="bin_wall_ny" class="static" type="box" size="0.14 0.005 0.06" pos="0 -0.135 0.06" rgba="0.2 0.35 0.55 1"/>
      <site name="bin_region" type="box" size="0.13 0.13 0.10" pos="0 0 0.10" rgba="0.2 0.35 0.55 0"/>
    </body>

    <!-- the four objects of seed 001 §4.1; each body origin lies on its bottom face -->
    <body name="cardboard_container" pos="0.55 0.22 0.0005" quat="0.9659258 0 0 0.2588190">
      <freejoint name="cardboard_container"/>
      <geom name="cardboard_container" class="object" type="box" size="0.07 0.02 0.02" pos="0 0 0.02" mass="0.080" rgba="0.72 0.58 0.38 1"/>
    </body>
    <body name="wooden_cube" pos="0.52 -0.06 0.0005" quat="0.9238795 0 0 0.3826834">
      <freejoint name="wooden_cube"/>
      <geom name="wooden_cube" class="object" type="box" size="0.02 0.02 0.02" pos="0 0 0.02" mass="0.020" rgba="0.80 0.62 0.36 1"/>
    </body>
    <!-- L-shape of two 14 x 1.2 x 6.5 cm plates (125 g), standing on their 14 x 1.2 edges -->
    <body name="l_shape_small" pos="0.72 0.02 0.0005" quat="0.8660254 0 0 -0.5">
      <freejoint name="l_shape_small"/>
      <geom name="l_shape_small_a" class="object" type="box" size="0.07 0.006 0.0325" pos="0.07 0.006 0.0325" mass="0.0625" rgba="0.55 0.7 0.45 1"/>
      <geom name="l_shape_small_b" class="object" type="box" size="0.006 0.07 0.0325" pos="0.006 0.082 0.0325" mass="0.0625" rgba="0.55 0.7 0.45 1"/>
    </body>
    <!-- L-shape of a 10 x 2.6 x 4 cm and an 11 x 2.6 x 9 cm plate (280 g, mass split by volume) -->
    <body name="l_shape_large" pos="0.68 -0.30 0.0005" quat="0.9914449 0 0 0.1305262">
      <freejoint name="l_shape_large"/>
      <geom name="l_shape_large_a" class="object" type="box" size="0.05 0.013 0.02" pos="0.05 0.013 0.02" mass="0.0806" rgba="0.75 0.45 0.4 1"/>
      <geom name="l_shape_large_b" class="object" type="box" size="0.013 0.055 0.045" pos="0.013 0.081 0.045" mass="0.1994" rgba="0.75 0.45 0.4 1"/>
    </body>
    <!-- A 12 x 12 x 16 cm box fixture (seed 003's test condition: the object on a box). A mocap
         body: parked under the floor, put under the wooden cube by `reset {fixture: "box"}`. -->
    <body name="box_fixture" mocap="true" pos="0 0 -3">
      <geom name="box_fixture" class="static" type="box" size="0.06 0.06 0.08" pos="0 0 0.08" rgba="0.45 0.5 0.58 1"/>
    </body>
  </worldbody>

  <actuator>
    <!-- joint servos of arm 1 (gripper arm); gravity is compensated by body gravcomp. Stiff enough
         (about 10 ms lag) that the constraint-cue loop through the master does not limit-cycle. -->
    <position name="a1_j1" joint="a1_j1" kp="16000" kv="320" forcerange="-600 600"/>
    <position name="a1_j2" joint="a1_j2" kp="16000" kv="320" forcerange="-600 600"/>
    <position name="a1_j3" joint="a1_j3" kp="12000" kv="220" forcerange="-400 400"/>
    <position name="a1_j4" joint="a1_j4" kp="2400" kv="36" forcerange="-120 120"/>
    <position name="a1_j5" joint="a1_j5" kp="2400" kv="36" forcerange="-120 120"/>
    <position name="a1_j6" joint="a1_j6" kp="1600" kv="20" forcerange="-80 80"/>
    <!-- force-limited parallel gripper: each finger servo pushes with at most 12 N -->
    <position name="a1_finger_left" joint="a1_finger_left" kp="600" kv="12" forcerange="-12 12" ctrlrange="0 0.05"/>
    <position name="a1_finger_right" joint="a1_finger_right" kp="600" kv="12" forcerange="-12 12" ctrlrange="0 0.05"/>
    <!-- joint servos of arm 2 (camera arm) -->
    <position name="a2_j1" joint="a2_j1" kp="16000" kv="320" forcerange="-600 600"/>
    <position name="a2_j2" joint="a2_j2" kp="16000" kv="320" forcerange="-600 600"/>
    <position name="a2_j3" joint="a2_j3" kp="12000" kv="220" forcerange="-400 400"/>
    <position name="a2_j4" joint="a2_j4" kp="2400" kv="36" forcerange="-120 120"/>
    <position name="a2_j5" joint="a2_j5" kp="2400" kv="36" forcerange="-120 120"/>
    <position name="a2_j6" joint="a2_j6" kp="1600" kv="20" forcerange="-80 80"/>
  </actuator>

  <keyframe>
    <!-- arm 1 ready above the table, gripper pointing down, open; arm 2 looking down at the table -->
    <key name="home" qpos="0 -1.5708 3.1416 0 1.5708 0  0.04 0.04  0 -1.5708 3.1416 0 1.5708 0
      0.55 0.22 0.0005 0.9659258 0 0 0.2588190
      0.52 -0.06 0.0005 0.9238795 0 0 0.3826834
      0.72 0.02 0.0005 0.8660254 0 0 -0.5
      0.68 -0.30 0.0005 0.9914449 0 0 0.1305262"
      ctrl="0 -1.5708 3.1416 0 1.5708 0  0.04 0.04  0 -1.5708 3.1416 0 1.5708 0"/>
  </keyframe>
</mujoco>
