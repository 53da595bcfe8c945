<?xml version="1.0"?>
<!--
  biped-bench walker: the planar 5-link boom biped of Kumar, Paul and Omkar,
  "Bipedal Walking Robot using Deep Deterministic Policy Gradient" (navuboy/ddpg_biped).
  This file is the single source of truth: every engine loads it, and
  biped_bench/model/spec.py reads every name and number from it.

  Frame: x forward (walking direction), y to the left, z up. The original URDF walks
  along -y with its joint axes along x; here the whole robot is turned +90 deg about z,
  so original (x, y, z) becomes (-y, x, z): joint axes along +y, COMs and inertias
  rotated accordingly (ixx and iyy swap). Positive hip angle swings the foot backward
  (extension), positive knee angle folds the shank backward (flexion), as in the original.

  Departures from the original, and why:
  - Collision shapes are primitives (the original uses STL meshes): each foot is a
    sphere of radius 0.01 m whose bottom is 0.02 m below the foot frame, where the
    original sole is. Thighs and shanks are capsules 22 mm thick, each given as the two
    spheres at its ends (radius 0.011 m at the hip and the knee; the foot's sphere at the
    ankle): against a flat ground a capsule touches first where one of its end spheres does,
    so the spheres are the capsule there, and every engine handles spheres the same way. With
    the fall threshold (waist 0.10 m below standing height) no link but a foot can reach the
    ground before an episode ends; they are there so that falls, drops and films after
    a fall stay physical (the knees land on the ground instead of sinking through it).
    Links never collide with each other, only with the ground.
  - Stump, slider and boom: the paper calls their masses negligible and leaves them out;
    engines need a positive mass on a link moved by a joint, so the slider and the boom
    carry 1 g each (0.2 % of the robot), as does the stump, welded to the ground, identically in every engine.
  - The waist inertia's product term (iyz 1.03e-4 in the original) is dropped: the waist
    never rotates, so it cannot affect the motion, and PyBullet ignores products of inertia.
  - The forward slider's range is -5 .. 100 m (original 0 .. 10 m), so that the start is
    not on a limit and the 10 m goal is not at one.
  - Foot inertia: the original gives only the foot's mass and COM; its diagonal inertia here
    is that of the original cylinder (radius 0.0125 m, height 0.02 m, axis vertical).
-->
<robot name="biped_bench_walker">
  <link name="world"/>

  <!-- Boom chain of the paper's Table IV: ground -> stump (fixed) -> slider (prismatic x)
       -> boom (fixed) -> waist (prismatic z). The waist translates and never rotates. -->
  <link name="stump">
    <!-- Fixed to the ground. An explicit mass keeps PyBullet from assuming 1 kg, and
         DART warns about zero masses; 1 g welded to the world moves nothing. -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
  </link>
  <joint name="ground_stump" type="fixed">
    <parent link="world"/>
    <child link="stump"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="slider">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
  </link>
  <joint name="outer_ring_inner_ring" type="prismatic">
    <parent link="stump"/>
    <child link="slider"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-5.0" upper="100.0" effort="0" velocity="100"/>
  </joint>

  <link name="boom">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
  </link>
  <joint name="slider_boom" type="fixed">
    <parent link="slider"/>
    <child link="boom"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="waist">
    <inertial>
      <origin xyz="0.0066 0 0.0245" rpy="0 0 0"/>
      <mass value="0.36416"/>
      <inertia ixx="1.0025e-3" ixy="0" ixz="0" iyy="1.1236e-3" iyz="0" izz="1.9310e-3"/>
    </inertial>
  </link>
  <!-- At joint zero the waist origin (the hip axis) is 0.41 m above the ground, as in the
       original: a straight leg reaches 0.385 m, so the robot hangs 2.5 cm in the air. -->
  <joint name="boom_waist" type="prismatic">
    <parent link="boom"/>
    <child link="waist"/>
    <origin xyz="0 0 0.41" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" effort="0" velocity="100"/>
  </joint>

  <!-- Right leg (y < 0) -->
  <link name="thighR">
    <inertial>
      <origin xyz="0 0 -0.095855" rpy="0 0 0"/>
      <mass value="0.045155"/>
      <inertia ixx="1.6103e-4" ixy="0" ixz="0" iyy="1.6030e-4" iyz="0" izz="5.917e-6"/>
    </inertial>
    <collision name="hipR_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.011"/>
      </geometry>
    </collision>
  </link>
  <joint name="waist_thighR" type="revolute">
    <parent link="waist"/>
    <child link="thighR"/>
    <origin xyz="0 -0.0775 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.8" upper="0.8" effort="30" velocity="7"/>
  </joint>

  <link name="shankR">
    <inertial>
      <origin xyz="0 0 -0.087546" rpy="0 0 0"/>
      <mass value="0.069508"/>
      <inertia ixx="2.4715e-4" ixy="0" ixz="0" iyy="2.4699e-4" iyz="0" izz="4.584e-6"/>
    </inertial>
    <collision name="kneeR_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.011"/>
      </geometry>
    </collision>
  </link>
  <joint name="thighR_shankR" type="revolute">
    <parent link="thighR"/>
    <child link="shankR"/>
    <origin xyz="0 0 -0.190" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.0012" upper="1.4" effort="30" velocity="7"/>
  </joint>

  <link name="footR">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.0098175"/>
      <inertia ixx="7.1076e-7" ixy="0" ixz="0" iyy="7.1076e-7" iyz="0" izz="7.6699e-7"/>
    </inertial>
    <collision name="footR_collision">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.01"/>
      </geometry>
    </collision>
  </link>
  <joint name="shankR_footR" type="fixed">
    <parent link="shankR"/>
    <child link="footR"/>
    <origin xyz="0 0 -0.175" rpy="0 0 0"/>
  </joint>

  <!-- Left leg (y > 0) -->
  <link name="thighL">
    <inertial>
      <origin xyz="0 0 -0.095855" rpy="0 0 0"/>
      <mass value="0.045155"/>
      <inertia ixx="1.6103e-4" ixy="0" ixz="0" iyy="1.6030e-4" iyz="0" izz="5.917e-6"/>
    </inertial>
    <collision name="hipL_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.011"/>
      </geometry>
    </collision>
  </link>
  <joint name="waist_thighL" type="revolute">
    <parent link="waist"/>
    <child link="thighL"/>
    <origin xyz="0 0.0775 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.8" upper="0.8" effort="30" velocity="7"/>
  </joint>

  <link name="shankL">
    <inertial>
      <origin xyz="0 0 -0.087546" rpy="0 0 0"/>
      <mass value="0.069508"/>
      <inertia ixx="2.4715e-4" ixy="0" ixz="0" iyy="2.4699e-4" iyz="0" izz="4.584e-6"/>
    </inertial>
    <collision name="kneeL_collision">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.011"/>
      </geometry>
    </collision>
  </link>
  <joint name="thighL_shankL" type="revolute">
    <parent link="thighL"/>
    <child link="shankL"/>
    <origin xyz="0 0 -0.190" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.0012" upper="1.4" effort="30" velocity="7"/>
  </joint>

  <link name="footL">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.0098175"/>
      <inertia ixx="7.1076e-7" ixy="0" ixz="0" iyy="7.1076e-7" iyz="0" izz="7.6699e-7"/>
    </inertial>
    <collision name="footL_collision">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry>
        <sphere radius="0.01"/>
      </geometry>
    </collision>
  </link>
  <joint name="shankL_footL" type="fixed">
    <parent link="shankL"/>
    <child link="footL"/>
    <origin xyz="0 0 -0.175" rpy="0 0 0"/>
  </joint>
</robot>
