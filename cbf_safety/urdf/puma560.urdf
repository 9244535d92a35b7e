<?xml version="1.0"?>
<!--
  puma560: the Unimation PUMA 560 of Peter Corke's Robotics Toolbox, standard DH model,
  written for cbf_safety (the manipulator of the paper's Sec. IV-B and V examples).

  Sources
  - Kinematics and dynamics: petercorke/robotics-toolbox-matlab models/mdl_puma560.m and
    petercorke/robotics-toolbox-python roboticstoolbox/models/DH/Puma560.py (same dynamics);
    parameters from B. Armstrong-Helouvry and P. Corke, "A search for consensus among model
    parameters reported for the PUMA 560 robot", ICRA 1994; joint limits from Wang and Chen 1991.
    Standard DH, T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), all joint offsets 0, SI units:
      i   d [m]     a [m]    alpha   m [kg]  COM r_i in DH frame i [m]   Ixx, Iyy, Izz [kg m2]
      1   0         0        +pi/2   0       (0, 0, 0)                   0, 0.35, 0
      2   0         0.4318   0       17.4    (-0.3638, 0.006, 0.2275)    0.13, 0.524, 0.539
      3   0.15005   0.0203   -pi/2   4.8     (-0.0203, -0.0141, 0.070)   0.066, 0.086, 0.0125
      4   0.4318    0        +pi/2   0.82    (0, 0.019, 0)               1.8e-3, 1.3e-3, 1.8e-3
      5   0         0        -pi/2   0.34    (0, 0, 0)                   0.3e-3, 0.4e-3, 0.3e-3
      6   0         0        0       0.09    (0, 0, 0.032)               0.15e-3, 0.15e-3, 0.04e-3
    Products of inertia are 0 in the source.

  Conversion DH -> URDF (derived by us)
  - URDF link_i is DH frame i-1 turned by q_i about its z axis; joint i+1 sits in link_i at
    xyz = (a_i, 0, d_i), rpy = (alpha_i, 0, 0), so DH frame i = link_i * that transform.
  - Link i's COM in link_i is (a_i, 0, d_i) + Rx(alpha_i) r_i; its inertia axes are rotated by
    Rx(alpha_i), which for alpha = +-pi/2 swaps Iyy and Izz.
  - d1 = 0: no 0.67183 m pedestal, so the world origin is on the J1 axis at the J2 height.

  What is approximate or chosen by us
  - Link 1 has no mass in the source (Armstrong found none); it keeps mass 0 and only its
    rotational inertia 0.35 kg m2 about the J1 axis.
  - Position limits: the MATLAB toolbox set [deg] +-160, -45..225, -225..45, -110..170, +-100,
    +-266 (the newer Python set is +-160, +-110, +-135, +-266, +-100, +-266).
  - Velocity limits: none published; generous values chosen by us (3 rad/s for J1-J3,
    5 rad/s for J4-J6). Effort limits: none published; generous values chosen by us.
  - Motor rotor inertia reflected through the gears, Jm G^2 = 0.784, 2.325, 0.577, 0.191,
    0.171, 0.194 kg m2, cannot be written in URDF: cbf_safety.core.robot_model applies it as
    Pinocchio armature (PUMA560_ARMATURE) when it loads this bundled file. Joint friction of
    the source model is not included.
  - No visual or collision geometry.

  Extra frames (massless links on fixed joints): wrist_center (DH frame 4, the common origin
  of DH frames 4, 5, 6) and flange (DH frame 6 = link_6).
-->
<robot name="puma560">

  <link name="base_link"/>

  <link name="link_1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0.35"/>
    </inertial>
  </link>

  <link name="link_2">
    <inertial>
      <origin xyz="0.068 0.006 0.2275" rpy="0 0 0"/>
      <mass value="17.4"/>
      <inertia ixx="0.13" ixy="0" ixz="0" iyy="0.524" iyz="0" izz="0.539"/>
    </inertial>
  </link>

  <link name="link_3">
    <inertial>
      <origin xyz="0 0.070 0.16415" rpy="0 0 0"/>
      <mass value="4.8"/>
      <inertia ixx="0.066" ixy="0" ixz="0" iyy="0.0125" iyz="0" izz="0.086"/>
    </inertial>
  </link>

  <link name="link_4">
    <inertial>
      <origin xyz="0 0 0.4508" rpy="0 0 0"/>
      <mass value="0.82"/>
      <inertia ixx="1.8e-3" ixy="0" ixz="0" iyy="1.8e-3" iyz="0" izz="1.3e-3"/>
    </inertial>
  </link>

  <link name="link_5">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.34"/>
      <inertia ixx="0.3e-3" ixy="0" ixz="0" iyy="0.3e-3" iyz="0" izz="0.4e-3"/>
    </inertial>
  </link>

  <link name="link_6">
    <inertial>
      <origin xyz="0 0 0.032" rpy="0 0 0"/>
      <mass value="0.09"/>
      <inertia ixx="0.15e-3" ixy="0" ixz="0" iyy="0.15e-3" iyz="0" izz="0.04e-3"/>
    </inertial>
  </link>

  <!-- joint i+1 origin in link_i: xyz = (a_i, 0, d_i), rpy = (alpha_i, 0, 0) -->
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-160 deg -->
    <limit lower="-2.7925268" upper="2.7925268" effort="200" velocity="3.0"/>
  </joint>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- -45 .. 225 deg -->
    <limit lower="-0.7853982" upper="3.9269908" effort="200" velocity="3.0"/>
  </joint>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.4318 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- -225 .. 45 deg -->
    <limit lower="-3.9269908" upper="0.7853982" effort="200" velocity="3.0"/>
  </joint>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.0203 0 0.15005" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- -110 .. 170 deg -->
    <limit lower="-1.9198622" upper="2.9670597" effort="50" velocity="5.0"/>
  </joint>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 0.4318" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-100 deg -->
    <limit lower="-1.7453293" upper="1.7453293" effort="50" velocity="5.0"/>
  </joint>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-266 deg -->
    <limit lower="-4.6425758" upper="4.6425758" effort="50" velocity="5.0"/>
  </joint>

  <!-- DH frame 4: the wrist centre, common origin of DH frames 4, 5 and 6 -->
  <link name="wrist_center"/>
  <joint name="link_4-wrist_center" type="fixed">
    <parent link="link_4"/>
    <child link="wrist_center"/>
    <origin xyz="0 0 0.4318" rpy="1.5707963267949 0 0"/>
  </joint>

  <!-- DH frame 6 (a6 = d6 = alpha6 = 0) -->
  <link name="flange"/>
  <joint name="link_6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

</robot>
