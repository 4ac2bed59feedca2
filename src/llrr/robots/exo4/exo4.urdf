<?xml version="1.0"?>
<!--
  exo4: a four-joint exoskeleton leg (left leg), an EXAMPLE for llrr, not a product.

  The exoskeleton's own structure only (masses in kg, lengths in m, inertias in kg m^2 about each
  inertial's centre of mass); the subject's thigh, shank and foot are added by llrr from exo4.toml
  (segment fractions of height and body mass). Link lengths are those of the reference subject
  (1.75 m): thigh 0.2405 x 1.75 = 0.420875 m, shank 0.2485 x 1.75 = 0.434875 m; llrr moves the knee
  and ankle to the subject's segment lengths (telescopic links).

  Frames: x forward, y to the left (lateral for this left leg), z up. q = 0 is standing: thigh and
  shank straight down, foot forward. Positive directions are anatomical: hip flexion (thigh forward),
  hip abduction (leg outward, +y), knee flexion (shank backward), ankle dorsiflexion (toes up).
  The base (pelvis mount) is fixed.
-->
<robot name="exo4">
  <link name="pelvis_mount"/>

  <joint name="hip_flexion" type="revolute">
    <parent link="pelvis_mount"/>
    <child link="hip_bracket"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.35" upper="2.09" effort="120" velocity="6"/>
  </joint>
  <!-- the bracket that carries the hip-abduction drive, beside the hip -->
  <link name="hip_bracket">
    <inertial>
      <origin xyz="0 0.08 0.02" rpy="0 0 0"/>
      <mass value="1.6"/>
      <inertia ixx="0.004747" ixy="0" ixz="0" iyy="0.002667" iyz="0" izz="0.004747"/>
    </inertial>
  </link>

  <joint name="hip_abduction" type="revolute">
    <parent link="hip_bracket"/>
    <child link="thigh_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.26" upper="0.52" effort="80" velocity="6"/>
  </joint>
  <!-- lateral thigh strut and cuff (a 0.42 m x 0.05 m cylinder) -->
  <link name="thigh_link">
    <inertial>
      <origin xyz="0 0.07 -0.19" rpy="0 0 0"/>
      <mass value="3.2"/>
      <inertia ixx="0.04904" ixy="0" ixz="0" iyy="0.04904" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <!-- the knee drive, fixed to the thigh strut (merged into thigh_link) -->
  <joint name="knee_drive_mount" type="fixed">
    <parent link="thigh_link"/>
    <child link="knee_drive"/>
    <origin xyz="0 0.08 -0.40" rpy="0 0 0"/>
  </joint>
  <link name="knee_drive">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.001274" ixy="0" ixz="0" iyy="0.001375" iyz="0" izz="0.001274"/>
    </inertial>
  </link>

  <joint name="knee" type="revolute">
    <parent link="thigh_link"/>
    <child link="shank_link"/>
    <origin xyz="0 0 -0.420875" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.09" upper="2.09" effort="100" velocity="6"/>
  </joint>
  <!-- lateral shank strut and cuff (a 0.43 m x 0.04 m cylinder) -->
  <link name="shank_link">
    <inertial>
      <origin xyz="0 0.06 -0.20" rpy="0 0 0"/>
      <mass value="2.4"/>
      <inertia ixx="0.03794" ixy="0" ixz="0" iyy="0.03794" iyz="0" izz="0.00192"/>
    </inertial>
  </link>
  <joint name="ankle_drive_mount" type="fixed">
    <parent link="shank_link"/>
    <child link="ankle_drive"/>
    <origin xyz="0 0.07 -0.40" rpy="0 0 0"/>
  </joint>
  <link name="ankle_drive">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00056" ixy="0" ixz="0" iyy="0.00064" iyz="0" izz="0.00056"/>
    </inertial>
  </link>

  <joint name="ankle" type="revolute">
    <parent link="shank_link"/>
    <child link="foot_link"/>
    <origin xyz="0 0 -0.434875" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.87" upper="0.35" effort="60" velocity="6"/>
  </joint>
  <!-- foot plate and binding (a 0.26 x 0.10 x 0.03 m plate) -->
  <link name="foot_link">
    <inertial>
      <origin xyz="0.05 0 -0.06" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.000908" ixy="0" ixz="0" iyy="0.005708" iyz="0" izz="0.006467"/>
    </inertial>
  </link>
  <!-- a frame under the plate (no mass) -->
  <joint name="sole_frame" type="fixed">
    <parent link="foot_link"/>
    <child link="sole"/>
    <origin xyz="0 0 -0.08" rpy="0 0 0"/>
  </joint>
  <link name="sole"/>
</robot>
