<!--
  Single-arm ABB YuMi (IRB 14050), 7 DoF, with a parallel-jaw servo gripper.

  Kinematics are the published ones of the community YuMi description (one arm of the IRB 14000 URDF,
  mounted as in the single-arm xacro): joint 1 sits 0.2048 m above the base with a yaw of pi, then each
  joint frame follows its parent with the URDF origin (xyz, rpy); every joint turns about its local z.
  URDF rpy is R = Rz(yaw) Ry(pitch) Rx(roll), which is MuJoCo's eulerseq="XYZ".
  Joint ranges are the published limits. Link masses are not published; the values here are chosen
  so the arm weighs about 9 kg. Gravity is compensated (gravcomp="1") as the real controller does.

  Collision filtering: arm geoms have contype=2 conaffinity=1, so the arm collides with the world and
  with props (contype=1 conaffinity=3) but never with itself.
-->
<mujoco model="abb_yumi_single_arm">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>

  <default>
    <default class="abb">
      <joint axis="0 0 1" armature="0.05" damping="6" frictionloss="0.05"/>
      <position kp="400" inheritrange="1" forcerange="-60 60"/>
      <geom contype="2" conaffinity="1" density="0" group="1" material="abb_grey"/>
      <default class="abb_joint_ring">
        <geom type="cylinder" material="abb_dark" contype="0" conaffinity="0"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.025" armature="0.01" damping="4" frictionloss="0"/>
        <position kp="1500" ctrlrange="0 0.025" forcerange="-20 20"/>
        <geom type="box" material="abb_finger" friction="1.5 0.01 0.001" condim="4"
              solref="0.004 1" solimp="0.95 0.99 0.001" priority="1"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="abb_grey" rgba="0.86 0.86 0.84 1" specular="0.3" shininess="0.4"/>
    <material name="abb_dark" rgba="0.25 0.26 0.28 1" specular="0.2"/>
    <material name="abb_finger" rgba="0.55 0.57 0.6 1" specular="0.5"/>
    <material name="abb_yellow" rgba="0.95 0.75 0.1 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="abb">
      <geom name="base_box" type="box" size="0.09 0.09 0.075" pos="0 0 0.075" mass="4"/>
      <geom name="base_top" type="cylinder" size="0.06 0.03" pos="0 0 0.175" mass="0.5"/>
      <geom name="base_logo" type="box" size="0.001 0.05 0.012" pos="0.0905 0 0.11" material="abb_yellow" contype="0" conaffinity="0" mass="0"/>
      <body name="link_1" pos="0 0 0.2048" euler="0 0 3.14159265" gravcomp="1">
        <joint name="joint_1" range="-2.94088 2.94088"/>
        <geom name="link_1_geom" type="capsule" fromto="0 0 0 0.03 0 0.1" size="0.05" mass="1.5"/>
        <body name="link_2" pos="0.03 0 0.1" euler="1.5707963 0 0" gravcomp="1">
          <joint name="joint_2" range="-2.50455 0.75922"/>
          <geom name="link_2_ring" class="abb_joint_ring" size="0.052 0.035"/>
          <geom name="link_2_geom" type="capsule" fromto="0 0 0 -0.03 0.17283 0" size="0.045" mass="1.5"/>
          <body name="link_3" pos="-0.03 0.17283 0" euler="-1.5707963 0 0" gravcomp="1">
            <joint name="joint_3" range="-2.94088 2.94088"/>
            <geom name="link_3_geom" type="capsule" fromto="0 0 0 -0.04188 0 0.07873" size="0.04" mass="1.2"/>
            <body name="link_4" pos="-0.04188 0 0.07873" euler="1.5707963 -1.5707963 0" gravcomp="1">
              <joint name="joint_4" range="-2.15548 1.39626"/>
              <geom name="link_4_ring" class="abb_joint_ring" size="0.043 0.033"/>
              <geom name="link_4_geom" type="capsule" fromto="0 0 0 0.0405 0.16461 0" size="0.038" mass="1.0"/>
              <body name="link_5" pos="0.0405 0.16461 0" euler="-1.5707963 0 0" gravcomp="1">
                <joint name="joint_5" range="-5.06145 5.06145"/>
                <geom name="link_5_geom" type="capsule" fromto="0 0 0 -0.027 0 0.10039" size="0.033" mass="0.8"/>
                <body name="link_6" pos="-0.027 0 0.10039" euler="1.5707963 0 0" gravcomp="1">
                  <joint name="joint_6" range="-1.53589 2.40855"/>
                  <geom name="link_6_ring" class="abb_joint_ring" size="0.034 0.03"/>
                  <geom name="link_6_geom" type="capsule" fromto="0 0 0 0.027 0.029 0" size="0.03" mass="0.5"/>
                  <body name="link_7" pos="0.027 0.029 0" euler="-1.5707963 0 0" gravcomp="1">
                    <joint name="joint_7" range="-3.99680 3.99680"/>
                    <geom name="flange" type="cylinder" size="0.028 0.0035" pos="0 0 0.0035" material="abb_dark" mass="0.1"/>
                    <body name="gripper" pos="0 0 0.007" euler="0 0 3.14159265" gravcomp="1">
                      <geom name="gripper_body" type="box" size="0.024 0.036 0.04" pos="0 0 0.042" material="abb_dark" mass="0.2"/>
                      <geom name="gripper_rail" type="box" size="0.034 0.012 0.004" pos="0 0 0.0817" material="abb_grey" mass="0.02"/>
                      <site name="tcp" pos="0 0 0.125" size="0.004" rgba="1 0 0 0.5" group="3"/>
                      <camera name="wrist_cam" pos="0 -0.055 0.03" xyaxes="-1 0 0 0 0.866 -0.5" fovy="75"/>
                      <body name="finger_left" pos="0 0 0.0837" gravcomp="1">
                        <joint name="finger_left_joint" class="finger" axis="1 0 0"/>
                        <geom name="finger_left_pad" class="finger" size="0.004 0.007 0.0275" pos="0.004 0 0.0275" mass="0.02"/>
                      </body>
                      <body name="finger_right" pos="0 0 0.0837" gravcomp="1">
                        <joint name="finger_right_joint" class="finger" axis="-1 0 0"/>
                        <geom name="finger_right_pad" class="finger" size="0.004 0.007 0.0275" pos="-0.004 0 0.0275" mass="0.02"/>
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
    <!-- the two jaws move together, as the servo gripper's mimic joint does -->
    <joint name="finger_mimic" joint1="finger_right_joint" joint2="finger_left_joint" polycoef="0 1 0 0 0"
           solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act_joint_1" class="abb" joint="joint_1"/>
    <position name="act_joint_2" class="abb" joint="joint_2"/>
    <position name="act_joint_3" class="abb" joint="joint_3"/>
    <position name="act_joint_4" class="abb" joint="joint_4" kp="300" forcerange="-40 40"/>
    <position name="act_joint_5" class="abb" joint="joint_5" kp="200" forcerange="-25 25"/>
    <position name="act_joint_6" class="abb" joint="joint_6" kp="150" forcerange="-20 20"/>
    <position name="act_joint_7" class="abb" joint="joint_7" kp="100" forcerange="-15 15"/>
    <position name="act_gripper" class="finger" joint="finger_left_joint"/>
  </actuator>
</mujoco>
