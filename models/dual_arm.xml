<!--
  dar-mujoco: the dual-arm robot of Pham et al., "Adaptive neural network based dynamic
  surface control for uncertain dual arm robots" (Table 1, eq. 1), as an MJCF model.

  Assumptions (see docs/errata.md for the conventions they follow from):
  - Two planar 2-link arms moving in the horizontal xy plane: hinge joints about z,
    gravity along -z, so gravity loads only the grasp, never the joints.
  - theta1, theta3 are absolute link angles from +x; theta2, theta4 are relative (eq. 1).
    At qpos = 0 every link points along +x.
  - Arm 1's base is at (+d2/2, 0) and its tip holds the payload's right end; arm 2's base
    is at (-d2/2, 0) and its tip holds the left end.
  - Each link has an explicit <inertial>: mass m_i, centre of mass k_i from its joint,
    inertia I_i about the centre of mass (about z; the in-plane axes never move).
  - The payload rides on planar joints (slide x, slide y, hinge z) whose values are the
    world coordinates of its centre and its yaw (the slide joints' ref is the body's pos).
  - The grasp: two body welds, forearm tip to payload end, with torquescale="0" (a point
    grasp; two rigid welds would leave the chain a single DoF). Inactive at start; the
    plant writes the relative pose into eq_data at the grasp instant so that activation
    does not snap.
  - Contacts are off everywhere: the robot, the payload and the obstacle are drawn only.

  The numbers below are Table 1's. dar_mujoco.load_model() overwrites every one of them
  from a dar_mujoco.RobotParams at load time (MjSpec), so RobotParams is their one home;
  a test checks that this file, compiled as it is, equals RobotParams().
-->
<mujoco model="dar_dual_arm">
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
        <joint name="theta1"/>
        <inertial pos="0.48 0 0" mass="1.5" diaginertia="0.0018 0.18 0.18"/>
        <geom name="arm1_link1" class="link" fromto="0 0 0 1.2 0 0" material="arm1"/>
        <body name="arm1_link2" pos="1.2 0 0">
          <joint name="theta2"/>
          <inertial pos="0.48 0 0" mass="1.5" diaginertia="0.0018 0.18 0.18"/>
          <geom name="arm1_elbow" type="sphere" size="0.03" material="joint"/>
          <geom name="arm1_link2" class="link" fromto="0 0 0 1.2 0 0" material="arm1"/>
          <site name="tip1" pos="1.2 0 0" size="0.025" rgba="0.1 0.2 0.5 1"/>
        </body>
      </body>
    </body>

    <!-- arm 2: base at (-d2/2, 0) -->
    <body name="arm2_base" pos="-0.6 0 0">
      <geom name="arm2_base" type="cylinder" size="0.06 0.03" material="joint"/>
      <body name="arm2_link1">
        <joint name="theta3"/>
        <inertial pos="0.48 0 0" mass="1.5" diaginertia="0.0018 0.18 0.18"/>
        <geom name="arm2_link1" class="link" fromto="0 0 0 1.2 0 0" material="arm2"/>
        <body name="arm2_link2" pos="1.2 0 0">
          <joint name="theta4"/>
          <inertial pos="0.48 0 0" mass="1.5" diaginertia="0.0018 0.18 0.18"/>
          <geom name="arm2_elbow" type="sphere" size="0.03" material="joint"/>
          <geom name="arm2_link2" class="link" fromto="0 0 0 1.2 0 0" material="arm2"/>
          <site name="tip2" pos="1.2 0 0" size="0.025" rgba="0.5 0.2 0.1 1"/>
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
    <weld name="grasp1" body1="arm1_link2" body2="payload" relpose="1.2 0 0 1 0 0 0"
          anchor="0.125 0 0" torquescale="0" active="false"
          solref="0.005 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
    <weld name="grasp2" body1="arm2_link2" body2="payload" relpose="1.2 0 0 1 0 0 0"
          anchor="-0.125 0 0" torquescale="0" active="false"
          solref="0.005 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
  </equality>

  <actuator>
    <motor name="u1" joint="theta1"/>
    <motor name="u2" joint="theta2"/>
    <motor name="u3" joint="theta3"/>
    <motor name="u4" joint="theta4"/>
  </actuator>
</mujoco>
