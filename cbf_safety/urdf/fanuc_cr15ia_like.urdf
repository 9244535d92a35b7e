<?xml version="1.0"?>
<!--
  fanuc_cr15ia_like: a 6-axis arm with the kinematics of the FANUC CR-15iA / M-10iD family,
  written for cbf_safety (kinematic model of the collaborative arm in the paper's Sec. VII).

  Sources
  - Link lengths (d4, d5, d6, a1, a2, a3) = (-700, 0, -75, 75, 640, 195) mm for the CR-15iA,
    the same as the ARC Mate 100iD / M-10iD, from a commercial SDK's published kinematic table.
  - Joint origins, axes and position ranges: FANUC's public ROS 2 description of the M-10iD/12,
    FANUC-CORPORATION/fanuc_description, fanuc_m10_description/urdf/m10_12-14d_urdf_macro.xacro
    (Apache-2.0): J1 at z = 0.45 m, J2 (+0.075, 0, 0), J3 (0, 0, 0.64), J4 (0, 0, 0.195),
    J5 (0.7, 0, 0), J6 at J5; axes +z, +y, -y, -x, -y, -x; ranges [deg] +-185, -90..145,
    -90..222, +-190, +-180, +-450; flange 0.075 m along x beyond J6.
  - Velocity limits: the CRX-10iA's published maximum speeds 120, 120, 180, 180, 180, 180 deg/s
    (CR-15iA speeds were not found; a collaborative arm runs well below the M-10iD's 260-720 deg/s).

  What is approximate
  - The real CR-15iA's joint ranges and speeds are unknown here: ranges are the M-10iD's,
    speeds the CRX-10iA's. Joint angles are URDF angles throughout (FANUC pendants show J3
    relative to the horizontal, J3_pendant = J3 + J2, in some interfaces; not here).
  - Inertial parameters are the M-10iD/12's (same link frames), rounded, with products of
    inertia dropped: about 145 kg in total including a 50 kg base. The CR-15iA with its soft
    covers is heavier (about 255 kg, unsure). Good enough for simulation, not for identification.
  - Effort limits [N m] are plausible values for a 15 kg payload arm chosen by us (they exceed
    the static gravity torques of this model with 15 kg at the flange), not published figures.
  - No visual or collision geometry.

  Frame names used by cbf_safety control points (massless links on fixed joints):
  upper_arm_mid (link_2, halfway J2 -> J3), elbow (J3 axis), forearm_mid (link_4, halfway
  between the J4 origin and the J5 centre), wrist (J5 centre), flange (0.075 m beyond J6 along
  the forearm, z out of the flange, REP-199 tool0 convention, x up at q = 0 as FANUC's tool
  frame), tool0 (coincident with flange).
-->
<robot name="fanuc_cr15ia_like">

  <!-- links with inertia -->
  <link name="base_link">
    <inertial>
      <origin xyz="0.008 -0.021 0.138" rpy="0 0 0"/>
      <mass value="50.0"/>
      <inertia ixx="0.83" ixy="0" ixz="0" iyy="0.83" iyz="0" izz="1.0"/>
    </inertial>
  </link>

  <link name="link_1">
    <inertial>
      <origin xyz="0.039 -0.018 -0.036" rpy="0 0 0"/>
      <mass value="26.4"/>
      <inertia ixx="0.30" ixy="0" ixz="0" iyy="0.25" iyz="0" izz="0.35"/>
    </inertial>
  </link>

  <link name="link_2">
    <inertial>
      <origin xyz="-0.022 -0.149 0.305" rpy="0 0 0"/>
      <mass value="26.0"/>
      <inertia ixx="1.10" ixy="0" ixz="0" iyy="1.12" iyz="0" izz="0.11"/>
    </inertial>
  </link>

  <link name="link_3">
    <inertial>
      <origin xyz="0.110 0.008 0.095" rpy="0 0 0"/>
      <mass value="31.2"/>
      <inertia ixx="0.45" ixy="0" ixz="0" iyy="0.41" iyz="0" izz="0.42"/>
    </inertial>
  </link>

  <link name="link_4">
    <inertial>
      <origin xyz="0.457 -0.044 -0.001" rpy="0 0 0"/>
      <mass value="9.7"/>
      <inertia ixx="0.027" ixy="0" ixz="0" iyy="0.161" iyz="0" izz="0.169"/>
    </inertial>
  </link>

  <link name="link_5">
    <inertial>
      <origin xyz="0.021 -0.015 0" rpy="0 0 0"/>
      <mass value="1.22"/>
      <inertia ixx="0.0018" ixy="0" ixz="0" iyy="0.0020" iyz="0" izz="0.0020"/>
    </inertial>
  </link>

  <link name="link_6">
    <inertial>
      <origin xyz="0.054 0 0" rpy="0 0 0"/>
      <mass value="0.235"/>
      <inertia ixx="0.00014" ixy="0" ixz="0" iyy="0.00011" iyz="0" izz="0.00011"/>
    </inertial>
  </link>

  <!-- revolute joints; velocity 120 deg/s = 2.0944 rad/s, 180 deg/s = 3.1416 rad/s -->
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.45" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <!-- +-185 deg -->
    <limit lower="-3.2288591" upper="3.2288591" effort="1200" velocity="2.0943951"/>
  </joint>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.075 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <!-- -90 .. 145 deg -->
    <limit lower="-1.5707963" upper="2.5307274" effort="1500" velocity="2.0943951"/>
  </joint>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.64" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <!-- -90 .. 222 deg -->
    <limit lower="-1.5707963" upper="3.8746309" effort="700" velocity="3.1415927"/>
  </joint>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.195" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <!-- +-190 deg -->
    <limit lower="-3.3161256" upper="3.3161256" effort="120" velocity="3.1415927"/>
  </joint>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.7 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <!-- +-180 deg -->
    <limit lower="-3.1415927" upper="3.1415927" effort="120" velocity="3.1415927"/>
  </joint>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <!-- +-450 deg -->
    <limit lower="-7.8539816" upper="7.8539816" effort="60" velocity="3.1415927"/>
  </joint>

  <!-- control-point frames: massless links on fixed joints -->
  <link name="upper_arm_mid"/>
  <joint name="link_2-upper_arm_mid" type="fixed">
    <parent link="link_2"/>
    <child link="upper_arm_mid"/>
    <origin xyz="0 0 0.32" rpy="0 0 0"/>
  </joint>

  <link name="elbow"/>
  <joint name="link_3-elbow" type="fixed">
    <parent link="link_3"/>
    <child link="elbow"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="forearm_mid"/>
  <joint name="link_4-forearm_mid" type="fixed">
    <parent link="link_4"/>
    <child link="forearm_mid"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>

  <link name="wrist"/>
  <joint name="link_5-wrist" type="fixed">
    <parent link="link_5"/>
    <child link="wrist"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- rpy (pi, -pi/2, 0): flange z = link_6 x (out of the flange), flange x = link_6 z -->
  <link name="flange"/>
  <joint name="link_6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0.075 0 0" rpy="3.14159265358979 -1.5707963267949 0"/>
  </joint>

  <link name="tool0"/>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

</robot>
