<!--
  The cloth-folding cell: a Kawada Nextage Open dual-arm robot (HIRO family) in front of a table with a
  grass sheet. Kinematics as published in the robot's URDF / OpenHRP model (../ROBOTS.md): the WAIST 0.97 m above
  the floor, the chest yaw joint on it, the head (pan, tilt) 0.5695 m above the chest with its camera, and two
  6-DoF arms whose shoulders sit 0.145 m either side of the chest axis at 0.370296 m, rolled by 15 degrees.
  Link masses and centres of mass are the URDF's. The hands are simple parallel grippers on the flange
  (the real hand is a chuck hand driven by air valves; its stroke and force are not published): two fingers
  slide along the hand's y axis and end in round fingertips, which hold a cloth where box pads lose it.

  The cloth (a flexcomp grid) is added with mujoco.MjSpec at build time (stagegym/envs/nextage/cloth.py).

  Frames: the robot faces +x; at the init pose the forearms point forward and the hands point down at the
  table. Joint names follow the robot's own: CHEST_JOINT0, HEAD_JOINT0/1, RARM_JOINT0..5, LARM_JOINT0..5.
-->
<mujoco model="nextage_cloth_fold">
  <compiler angle="radian" autolimits="true"/>
  <!-- CG on a pyramidal cone, 50 iterations: 1.3x the speed of Newton on an elliptic cone here with the same folds;
       at 20-40 iterations a laid fold can creep open (measured on the scripted folds) -->
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal" solver="CG" iterations="50" tolerance="1e-8"/>
  <size memory="16M"/>
  <visual>
    <global offwidth="640" offheight="480" azimuth="180" elevation="-30"/>
    <quality shadowsize="2048"/>
    <map znear="0.01" zfar="6"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>

  <default>
    <position kp="300" forcerange="-80 80"/>
    <!-- the robot's joints (the cloth's vertex joints take MuJoCo's defaults: a flex refuses joint damping) -->
    <default class="robot">
      <joint armature="0.05" damping="2"/>
    </default>
    <default class="link">
      <geom type="capsule" contype="0" conaffinity="0" group="1" material="white" mass="0"/>
    </default>
    <default class="finger">
      <joint type="slide" range="0 0.045" damping="5" armature="0.01"/>
      <geom type="capsule" size="0.004" contype="4" conaffinity="0" condim="4" friction="1.5 0.02 0.001"
            solref="0.004 1" material="dark" mass="0.02" group="1"/>
    </default>
  </default>

  <asset>
    <texture name="grass" type="2d" builtin="flat" rgb1="0.2 0.42 0.18" rgb2="0.15 0.35 0.12" mark="random" random="0.4" width="256" height="256"/>
    <material name="grass" texture="grass" texrepeat="6 6" specular="0" shininess="0"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.5 0.5 0.52" rgb2="0.45 0.45 0.47" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <material name="white" rgba="0.92 0.92 0.9 1" specular="0.3" shininess="0.3"/>
    <material name="grey" rgba="0.55 0.57 0.6 1"/>
    <material name="dark" rgba="0.15 0.15 0.17 1"/>
    <material name="wood" rgba="0.55 0.42 0.3 1"/>
  </asset>

  <worldbody>
    <light name="ceiling" pos="0.6 0 3" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="floor" contype="0" conaffinity="0"/>

    <!-- table top at z = 0.84; the grass sheet is its collision surface (a plane: half the contacts of a box).
         It meets the cloth only: fingertips that pressed on it would be held by friction and could not close -->
    <body name="table" pos="0.42 0 0">
      <geom name="table_top" type="box" pos="0 0 0.825" size="0.3 0.5 0.015" material="wood" contype="0" conaffinity="0"/>
      <geom name="table_leg" type="box" pos="0 0 0.405" size="0.25 0.45 0.405" material="grey" contype="0" conaffinity="0"/>
      <geom name="sheet" type="plane" pos="0 0 0.84" size="0.3 0.5 0.01" material="grass" contype="1" conaffinity="2" condim="3" friction="0.8 0.02 0.001"/>
    </body>

    <!-- views: the top camera is orthographic over the table, for the cloth's area (segmentation) and for a plan view -->
    <camera name="top" pos="0.38 0 1.8" xyaxes="0 -1 0 1 0 0" projection="orthographic" fovy="0.7"/>
    <camera name="front" pos="1.6 -0.9 1.55" xyaxes="0.5 0.866 0 -0.35 0.2 0.915" fovy="45"/>

    <body name="WAIST" pos="0 0 0.97" childclass="robot">
      <inertial pos="0 0 -0.1" mass="30" diaginertia="1 1 1"/>
      <geom name="stand" class="link" type="cylinder" pos="0 0 -0.5" size="0.12 0.47" material="grey"/>
      <geom name="waist" class="link" type="box" pos="-0.02 0 0.05" size="0.11 0.13 0.08"/>
      <body name="CHEST_JOINT0_Link">
        <joint name="CHEST_JOINT0" axis="0 0 1" range="-2.84489 2.84489"/>
        <inertial pos="0 0 0.25" mass="3" diaginertia="0.1 0.1 0.1"/>
        <geom name="chest" class="link" type="box" pos="-0.03 0 0.3" size="0.1 0.14 0.12"/>
        <body name="HEAD_JOINT0_Link" pos="0 0 0.5695">
          <joint name="HEAD_JOINT0" axis="0 0 1" range="-1.22173 1.22173"/>
          <inertial pos="-2.3e-5 0.00548 -0.00784" mass="0.317929" diaginertia="0.001 0.001 0.001"/>
          <geom name="neck" class="link" type="cylinder" pos="0 0 -0.04" size="0.03 0.04"/>
          <body name="HEAD_JOINT1_Link">
            <joint name="HEAD_JOINT1" axis="0 1 0" range="-0.349066 1.22173"/>
            <inertial pos="0 0 0.07" mass="0.0808593" diaginertia="0.0005 0.0005 0.0005"/>
            <geom name="head" class="link" type="box" pos="0.0 0 0.08" size="0.06 0.1 0.07"/>
            <geom name="eye_r" class="link" type="cylinder" pos="0.06 -0.07 0.095" size="0.018 0.004" zaxis="1 0 0" material="dark"/>
            <geom name="eye_l" class="link" type="cylinder" pos="0.06 0.07 0.095" size="0.018 0.004" zaxis="1 0 0" material="dark"/>
            <!-- the head camera between CAMERA_HEAD_R/L (0.059959, -/+0.069754, 0.095), looking along +x and
                 pitched down 0.25 rad in its mount as the published head-mount cameras are -->
            <camera name="head" pos="0.06 0 0.095" xyaxes="0 -1 0 0.2474 0 0.9689" fovy="52"/>
          </body>
        </body>

        <!-- right arm -->
        <body name="RARM_JOINT0_Link" pos="0 -0.145 0.370296" euler="0.261799 0 0">
          <joint name="RARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <inertial pos="-0.00226 -0.00521 0.01561" mass="1.32626" diaginertia="0.003 0.003 0.003"/>
          <geom name="r_shoulder" class="link" type="cylinder" size="0.05 0.04"/>
          <body name="RARM_JOINT1_Link">
            <joint name="RARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <inertial pos="-5e-5 -0.05831 -0.10706" mass="1.14898" diaginertia="0.01 0.01 0.003"/>
            <geom name="r_upper" class="link" fromto="0 -0.07 0 0 -0.095 -0.25" size="0.045"/>
            <body name="RARM_JOINT2_Link" pos="0 -0.095 -0.25">
              <joint name="RARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <inertial pos="-0.03 0 -0.07151" mass="0.577518" diaginertia="0.003 0.003 0.001"/>
              <geom name="r_elbow" class="link" fromto="0 0 0 -0.03 0 0" size="0.04"/>
              <body name="RARM_JOINT3_Link" pos="-0.03 0 0">
                <joint name="RARM_JOINT3" axis="0 0 1" range="-2.87979 1.8326"/>
                <inertial pos="0 0 -0.20273" mass="0.457418" diaginertia="0.003 0.003 0.0005"/>
                <geom name="r_forearm" class="link" fromto="0 0 -0.02 0 0 -0.235" size="0.035"/>
                <body name="RARM_JOINT4_Link" pos="0 0 -0.235">
                  <joint name="RARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <inertial pos="0.00243 0 -0.0577" mass="0.418434" diaginertia="0.001 0.001 0.001"/>
                  <geom name="r_wrist" class="link" fromto="0 0 0 -0.047 0 -0.09" size="0.03"/>
                  <body name="RARM_JOINT5_Link" pos="-0.047 0 -0.09">
                    <joint name="RARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <inertial pos="-0.04848 0 -0.0389" mass="1.05156" diaginertia="0.002 0.002 0.002"/>
                    <geom name="r_flange" class="link" type="cylinder" fromto="0 0 0 -0.065 0 0" size="0.035" material="grey"/>
                    <body name="r_hand" pos="-0.065 0 0">
                      <geom name="r_palm" class="link" type="box" pos="-0.02 0 0" size="0.02 0.05 0.025" material="grey"/>
                      <site name="r_tcp" pos="-0.1 0 0" size="0.006" rgba="1 0 0 0.5" group="4"/>
                      <body name="r_finger_a" pos="-0.04 0.002 0">
                        <joint name="r_finger_a" class="finger" axis="0 1 0"/>
                        <geom name="r_pad_a" class="finger" fromto="0 0 0 -0.064 0 0"/>
                      </body>
                      <body name="r_finger_b" pos="-0.04 -0.002 0">
                        <joint name="r_finger_b" class="finger" axis="0 -1 0"/>
                        <geom name="r_pad_b" class="finger" fromto="0 0 0 -0.064 0 0"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>

        <!-- left arm: the right arm mirrored in y (ARM_JOINT3's range mirrored as published) -->
        <body name="LARM_JOINT0_Link" pos="0 0.145 0.370296" euler="-0.261799 0 0">
          <joint name="LARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <inertial pos="-0.00226 0.00521 0.01561" mass="1.32626" diaginertia="0.003 0.003 0.003"/>
          <geom name="l_shoulder" class="link" type="cylinder" size="0.05 0.04"/>
          <body name="LARM_JOINT1_Link">
            <joint name="LARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <inertial pos="-5e-5 0.05831 -0.10706" mass="1.14898" diaginertia="0.01 0.01 0.003"/>
            <geom name="l_upper" class="link" fromto="0 0.07 0 0 0.095 -0.25" size="0.045"/>
            <body name="LARM_JOINT2_Link" pos="0 0.095 -0.25">
              <joint name="LARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <inertial pos="-0.03 0 -0.07151" mass="0.577518" diaginertia="0.003 0.003 0.001"/>
              <geom name="l_elbow" class="link" fromto="0 0 0 -0.03 0 0" size="0.04"/>
              <body name="LARM_JOINT3_Link" pos="-0.03 0 0">
                <joint name="LARM_JOINT3" axis="0 0 1" range="-1.8326 2.87979"/>
                <inertial pos="0 0 -0.20273" mass="0.457418" diaginertia="0.003 0.003 0.0005"/>
                <geom name="l_forearm" class="link" fromto="0 0 -0.02 0 0 -0.235" size="0.035"/>
                <body name="LARM_JOINT4_Link" pos="0 0 -0.235">
                  <joint name="LARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <inertial pos="0.00243 0 -0.0577" mass="0.418434" diaginertia="0.001 0.001 0.001"/>
                  <geom name="l_wrist" class="link" fromto="0 0 0 -0.047 0 -0.09" size="0.03"/>
                  <body name="LARM_JOINT5_Link" pos="-0.047 0 -0.09">
                    <joint name="LARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <inertial pos="-0.04848 0 -0.0389" mass="1.05156" diaginertia="0.002 0.002 0.002"/>
                    <geom name="l_flange" class="link" type="cylinder" fromto="0 0 0 -0.065 0 0" size="0.035" material="grey"/>
                    <body name="l_hand" pos="-0.065 0 0">
                      <geom name="l_palm" class="link" type="box" pos="-0.02 0 0" size="0.02 0.05 0.025" material="grey"/>
                      <site name="l_tcp" pos="-0.1 0 0" size="0.006" rgba="1 0 0 0.5" group="4"/>
                      <body name="l_finger_a" pos="-0.04 0.002 0">
                        <joint name="l_finger_a" class="finger" axis="0 1 0"/>
                        <geom name="l_pad_a" class="finger" fromto="0 0 0 -0.064 0 0"/>
                      </body>
                      <body name="l_finger_b" pos="-0.04 -0.002 0">
                        <joint name="l_finger_b" class="finger" axis="0 -1 0"/>
                        <geom name="l_pad_b" class="finger" fromto="0 0 0 -0.064 0 0"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- each hand's fingers move together, as a parallel gripper's -->
    <joint name="r_fingers" joint1="r_finger_a" joint2="r_finger_b" polycoef="0 1 0 0 0" solref="0.005 1"/>
    <joint name="l_fingers" joint1="l_finger_a" joint2="l_finger_b" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="CHEST_JOINT0" joint="CHEST_JOINT0" kp="800" forcerange="-200 200"/>
    <position name="HEAD_JOINT0" joint="HEAD_JOINT0" kp="20" forcerange="-10 10"/>
    <position name="HEAD_JOINT1" joint="HEAD_JOINT1" kp="20" forcerange="-10 10"/>
    <position name="RARM_JOINT0" joint="RARM_JOINT0"/>
    <position name="RARM_JOINT1" joint="RARM_JOINT1"/>
    <position name="RARM_JOINT2" joint="RARM_JOINT2"/>
    <position name="RARM_JOINT3" joint="RARM_JOINT3" kp="100" forcerange="-30 30"/>
    <position name="RARM_JOINT4" joint="RARM_JOINT4" kp="100" forcerange="-30 30"/>
    <position name="RARM_JOINT5" joint="RARM_JOINT5" kp="100" forcerange="-30 30"/>
    <position name="LARM_JOINT0" joint="LARM_JOINT0"/>
    <position name="LARM_JOINT1" joint="LARM_JOINT1"/>
    <position name="LARM_JOINT2" joint="LARM_JOINT2"/>
    <position name="LARM_JOINT3" joint="LARM_JOINT3" kp="100" forcerange="-30 30"/>
    <position name="LARM_JOINT4" joint="LARM_JOINT4" kp="100" forcerange="-30 30"/>
    <position name="LARM_JOINT5" joint="LARM_JOINT5" kp="100" forcerange="-30 30"/>
    <!-- grippers: the target is the opening of each finger (0 closed, 0.045 open); force-limited so a closed hand squeezes -->
    <position name="r_gripper" joint="r_finger_a" kp="200" forcerange="-15 15" ctrlrange="0 0.045"/>
    <position name="l_gripper" joint="l_finger_a" kp="200" forcerange="-15 15" ctrlrange="0 0.045"/>
  </actuator>
</mujoco>
