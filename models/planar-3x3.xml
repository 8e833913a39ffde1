<!--
  dar-mujoco: two planar 3-link arms in the paper's proportions (robot planar-3x3), the
  paper's payload and task. The same conventions as dual_arm.xml (the paper's robot):
  - hinges about z, gravity along -z (it loads only the grasp); joint angles relative, the
    first from +x; at qpos = 0 every link points along +x;
  - arm 1's base at (+d2/2, 0), its tip holding the payload's right end; arm 2's at (-d2/2, 0);
  - explicit <inertial>s, the payload on planar joints, two point welds (torquescale 0) for
    the grasp, contacts off.
  The numbers: each arm's reach is the paper's (2.4 m) in three equal links of 0.8 m, each a
  uniform rod's share of the paper's link: mass 1 kg, centre of mass at 0.4 of its length
  (the paper's k_i / l_i = 0.48 / 1.2), inertia m l^2 / 12 about the centre of mass; joint
  damping 110 N m s/rad, the paper's. The preset planar-3x3-carry holds them ([robot]) and
  dar_mujoco.load_model() writes them into this file at load time; a test checks that this
  file, compiled as it is, equals them.
-->
<mujoco model="dar_planar_3x3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0001" gravity="0 0 -9.8" integrator="implicitfast"/>

  <visual>
    <global offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.9" rgb2="0.85 0.85 0.83"
             width="512" height="512"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
    <material name="arm1" rgba="0.18 0.42 0.80 1"/>
    <material name="arm2" rgba="0.85 0.35 0.15 1"/>
    <material name="joint" rgba="0.2 0.2 0.2 1"/>
    <material name="payload" rgba="0.20 0.70 0.30 1"/>
    <material name="obstacle" rgba="0.75 0.10 0.10 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint type="hinge" axis="0 0 1" damping="110"/>
    <motor gear="1"/>
    <default class="link">
      <geom type="capsule" size="0.02"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0.9 4" dir="0 0 -1" directional="true" castshadow="true"/>
    <geom name="table" type="plane" pos="0 0.9 -0.08" size="2.4 1.8 0.1" material="table"/>
    <geom name="obstacle" type="cylinder" pos="0 1.4 0" size="0.025 0.04" material="obstacle"/>
    <camera name="overview" pos="0 0.85 3.6" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <!-- from the front and above: a payload that falls (the contact grasp) is seen to fall -->
    <camera name="oblique" pos="0 -0.9 2.0" xyaxes="1 0 0 0 0.725 0.689" fovy="45"/>

    <!-- arm 1: base at (+d2/2, 0) -->
    <body name="arm1_base" pos="0.6 0 0">
      <geom name="arm1_base" type="cylinder" size="0.06 0.03" material="joint"/>
      <body name="arm1_link1">
        <joint name="q1"/>
        <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
        <geom name="arm1_link1" class="link" fromto="0 0 0 0.8 0 0" material="arm1"/>
        <body name="arm1_link2" pos="0.8 0 0">
          <joint name="q2"/>
          <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
          <geom name="arm1_joint2" type="sphere" size="0.03" material="joint"/>
          <geom name="arm1_link2" class="link" fromto="0 0 0 0.8 0 0" material="arm1"/>
          <body name="arm1_link3" pos="0.8 0 0">
            <joint name="q3"/>
            <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
            <geom name="arm1_joint3" type="sphere" size="0.03" material="joint"/>
            <geom name="arm1_link3" class="link" fromto="0 0 0 0.8 0 0" material="arm1"/>
            <site name="tip1" pos="0.8 0 0" size="0.025" rgba="0.1 0.2 0.5 1"/>
          </body>
        </body>
      </body>
    </body>

    <!-- arm 2: base at (-d2/2, 0) -->
    <body name="arm2_base" pos="-0.6 0 0">
      <geom name="arm2_base" type="cylinder" size="0.06 0.03" material="joint"/>
      <body name="arm2_link1">
        <joint name="q4"/>
        <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
        <geom name="arm2_link1" class="link" fromto="0 0 0 0.8 0 0" material="arm2"/>
        <body name="arm2_link2" pos="0.8 0 0">
          <joint name="q5"/>
          <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
          <geom name="arm2_joint2" type="sphere" size="0.03" material="joint"/>
          <geom name="arm2_link2" class="link" fromto="0 0 0 0.8 0 0" material="arm2"/>
          <body name="arm2_link3" pos="0.8 0 0">
            <joint name="q6"/>
            <inertial pos="0.32 0 0" mass="1" diaginertia="0.00053333333333333 0.053333333333333 0.053333333333333"/>
            <geom name="arm2_joint3" type="sphere" size="0.03" material="joint"/>
            <geom name="arm2_link3" class="link" fromto="0 0 0 0.8 0 0" material="arm2"/>
            <site name="tip2" pos="0.8 0 0" size="0.025" rgba="0.5 0.2 0.1 1"/>
          </body>
        </body>
      </body>
    </body>

    <!-- payload: length d1, at the grasp pose, centre (-0.4, 1.4) -->
    <body name="payload" pos="-0.4 1.4 0">
      <joint name="payload_x" type="slide" axis="1 0 0" ref="-0.4" damping="0"/>
      <joint name="payload_y" type="slide" axis="0 1 0" ref="1.4" damping="0"/>
      <joint name="payload_yaw" type="hinge" axis="0 0 1" damping="0"/>
      <inertial pos="0 0 0" mass="1.5" diaginertia="0.0078125 0.0078125 0.0078125"/>
      <geom name="payload" type="box" size="0.125 0.03 0.02" material="payload"/>
      <site name="payload_end1" pos="0.125 0 0" size="0.012" rgba="0.1 0.4 0.1 1"/>
      <site name="payload_end2" pos="-0.125 0 0" size="0.012" rgba="0.1 0.4 0.1 1"/>
    </body>
  </worldbody>

  <equality>
    <!-- relpose: the tip in the forearm's frame; anchor: the payload end in the payload's -->
    <weld name="grasp1" body1="arm1_link3" body2="payload" relpose="0.8 0 0 1 0 0 0"
          anchor="0.125 0 0" torquescale="0" active="false"
          solref="0.005 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
    <weld name="grasp2" body1="arm2_link3" body2="payload" relpose="0.8 0 0 1 0 0 0"
          anchor="-0.125 0 0" torquescale="0" active="false"
          solref="0.005 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
  </equality>

  <actuator>
    <motor name="u1" joint="q1"/>
    <motor name="u2" joint="q2"/>
    <motor name="u3" joint="q3"/>
    <motor name="u4" joint="q4"/>
    <motor name="u5" joint="q5"/>
    <motor name="u6" joint="q6"/>
  </actuator>
</mujoco>
