<!--
  The pile-loading site: ground, lights, cameras and a compact articulated wheel-loader of the Avant 635
  class (wheelbase 1.2 m with both axles 0.6 m from the articulation joint, width 1.29 m, ~1.6 t,
  articulation limit 40 deg, lift height ~2.8 m: ../ROBOTS.md facts used as published).
  The granular pile (a heightfield and a pool of particles) and the season's looks are added to this
  spec with mujoco.MjSpec at build time (stagegym/envs/loader/soil.py, seasons.py).

  Frames: the machine faces +x. The rear frame carries the engine and is the free root; the front frame
  hangs on the vertical articulation joint `steer` and carries the cabin (with the egocentric stereo
  camera), the boom (hinge `boom`, a locked telescopic slide `telescope`) and the bucket (hinge `bucket`).
  Wheels collide as spheres (cheap and smooth on a heightfield) and are drawn as cylinders.
-->
<mujoco model="pile_loading">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" solver="CG" iterations="20" tolerance="1e-6" cone="pyramidal"/>
  <size memory="32M"/>
  <visual>
    <global offwidth="640" offheight="480" azimuth="120" elevation="-20"/>
    <quality shadowsize="2048"/>
    <map znear="0.02" zfar="60"/>
    <headlight ambient="0.05 0.05 0.05" diffuse="0.25 0.25 0.25" specular="0.05 0.05 0.05"/>
  </visual>

  <default>
    <!-- contact time constant at least 3 physics steps (10 ms): stiffer contacts store energy and launch the machine -->
    <geom solref="0.03 1" solimp="0.9 0.95 0.002"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="body_col">
      <geom contype="2" conaffinity="1" group="3" rgba="0.8 0.5 0.1 1"/>
    </default>
    <default class="wheel">
      <geom type="sphere" size="0.29" contype="2" conaffinity="1" friction="1.0 0.02 0.001" condim="3" group="3" mass="40"/>
    </default>
    <default class="tyre">
      <geom type="cylinder" size="0.29 0.13" euler="1.5708 0 0" contype="0" conaffinity="0" group="1" rgba="0.08 0.08 0.08 1" mass="0"/>
    </default>
    <default class="bucket_plate">
      <geom type="box" contype="2" conaffinity="1" condim="3" friction="0.7 0.01 0.001" rgba="0.85 0.55 0.08 1" group="1"/>
    </default>
  </default>

  <asset>
    <material name="paint" rgba="0.9 0.55 0.08 1" specular="0.3" shininess="0.4"/>
    <material name="dark_metal" rgba="0.18 0.18 0.2 1" specular="0.2"/>
    <material name="glass" rgba="0.5 0.6 0.7 0.35"/>
  </asset>

  <worldbody>
    <!-- season looks set their diffuse, ambient and direction (seasons.py) -->
    <light name="sun" pos="0 0 20" dir="0.3 0.2 -1" directional="true" diffuse="0.8 0.8 0.8" ambient="0.3 0.3 0.3" castshadow="true"/>
    <!-- fixed third-person view of the approach and the scoop -->
    <camera name="site_cam" pos="2.6 -8.5 3.6" xyaxes="0.96 0.28 0 -0.12 0.42 0.9" fovy="45"/>

    <body name="rear_frame" pos="0 0 0.29">
      <freejoint name="root"/>
      <geom name="rear_chassis" class="body_col" type="box" pos="-0.7 0 0.22" size="0.5 0.5 0.25" mass="850" material="paint" group="1"/>
      <geom name="engine_hood" class="visual" type="box" pos="-0.8 0 0.5" size="0.38 0.42 0.06" material="dark_metal" mass="0"/>
      <geom name="counterweight" class="visual" type="box" pos="-1.22 0 0.15" size="0.06 0.5 0.2" material="dark_metal" mass="0"/>
      <body name="wheel_rl" pos="-0.6 0.5 0">
        <joint name="wheel_rl" type="hinge" axis="0 1 0" damping="5" armature="2"/>
        <geom name="wheel_rl" class="wheel"/>
        <geom name="tyre_rl" class="tyre"/>
      </body>
      <body name="wheel_rr" pos="-0.6 -0.5 0">
        <joint name="wheel_rr" type="hinge" axis="0 1 0" damping="5" armature="2"/>
        <geom name="wheel_rr" class="wheel"/>
        <geom name="tyre_rr" class="tyre"/>
      </body>

      <body name="front_frame" pos="0 0 0">
        <joint name="steer" type="hinge" axis="0 0 1" range="-0.7 0.7" damping="3000" armature="200"/>
        <geom name="front_chassis" class="body_col" type="box" pos="0.42 0 0.12" size="0.42 0.36 0.16" mass="420" material="paint" group="1"/>
        <geom name="seat" class="visual" type="box" pos="0.05 0 0.5" size="0.2 0.22 0.06" material="dark_metal" mass="0"/>
        <geom name="rops_post_l" class="visual" type="capsule" fromto="-0.2 0.42 0.25 -0.2 0.42 1.45" size="0.035" material="dark_metal" mass="0"/>
        <geom name="rops_post_r" class="visual" type="capsule" fromto="-0.2 -0.42 0.25 -0.2 -0.42 1.45" size="0.035" material="dark_metal" mass="0"/>
        <geom name="rops_front_l" class="visual" type="capsule" fromto="0.45 0.42 0.25 0.3 0.42 1.45" size="0.03" material="dark_metal" mass="0"/>
        <geom name="rops_front_r" class="visual" type="capsule" fromto="0.45 -0.42 0.25 0.3 -0.42 1.45" size="0.03" material="dark_metal" mass="0"/>
        <geom name="roof" class="visual" type="box" pos="0.05 0 1.47" size="0.33 0.46 0.025" material="paint" mass="0"/>
        <!-- the left and right images of a stereo camera (12 cm baseline) on the cabin roof, facing the bucket -->
        <camera name="cabin_left" pos="0.36 0.06 1.42" xyaxes="0 -1 0 0.57 0 0.82" fovy="75"/>
        <camera name="cabin_right" pos="0.36 -0.06 1.42" xyaxes="0 -1 0 0.57 0 0.82" fovy="75"/>
        <site name="cabin" pos="0.05 0 0.9" size="0.05"/>
        <body name="wheel_fl" pos="0.6 0.5 0">
          <joint name="wheel_fl" type="hinge" axis="0 1 0" damping="5" armature="2"/>
          <geom name="wheel_fl" class="wheel"/>
          <geom name="tyre_fl" class="tyre"/>
        </body>
        <body name="wheel_fr" pos="0.6 -0.5 0">
          <joint name="wheel_fr" type="hinge" axis="0 1 0" damping="5" armature="2"/>
          <geom name="wheel_fr" class="wheel"/>
          <geom name="tyre_fr" class="tyre"/>
        </body>

        <!-- boom pivot behind the cabin; at boom = 0 the boom points 23 deg down to the bucket pivot -->
        <body name="boom" pos="-0.25 0 0.78" euler="0 0.40 0">
          <joint name="boom" type="hinge" axis="0 -1 0" range="-0.05 1.35" damping="4000" armature="300"/>
          <geom name="boom_l" class="visual" type="capsule" fromto="0 0.62 0 1.6 0.62 0" size="0.06" material="paint" mass="70"/>
          <geom name="boom_r" class="visual" type="capsule" fromto="0 -0.62 0 1.6 -0.62 0" size="0.06" material="paint" mass="70"/>
          <geom name="boom_cross" class="visual" type="capsule" fromto="1.2 0.62 0 1.2 -0.62 0" size="0.05" material="paint" mass="20"/>
          <body name="boom_ext" pos="0 0 0">
            <joint name="telescope" type="slide" axis="1 0 0" range="0 0.6" damping="4000" armature="100"/>
            <geom name="ext_l" class="visual" type="capsule" fromto="1.4 0.62 0 2.02 0.62 0" size="0.045" material="dark_metal" mass="15"/>
            <geom name="ext_r" class="visual" type="capsule" fromto="1.4 -0.62 0 2.02 -0.62 0" size="0.045" material="dark_metal" mass="15"/>
            <!-- bucket pivot at the boom tip; the bucket frame is level at boom = bucket = 0 -->
            <body name="bucket" pos="2.02 0 0" euler="0 -0.40 0">
              <joint name="bucket" type="hinge" axis="0 -1 0" range="-0.8 1.3" damping="600" armature="40"/>
              <geom name="bucket_floor" class="bucket_plate" pos="0.31 0 -0.25" size="0.31 0.6 0.02" mass="50"/>
              <geom name="bucket_back" class="bucket_plate" pos="0 0 0.0" size="0.02 0.6 0.25" mass="35"/>
              <geom name="bucket_top" class="bucket_plate" pos="0.07 0 0.24" size="0.07 0.6 0.015" mass="8"/>
              <geom name="bucket_side_l" class="bucket_plate" pos="0.31 0.6 -0.03" size="0.31 0.015 0.22" mass="10"/>
              <geom name="bucket_side_r" class="bucket_plate" pos="0.31 -0.6 -0.03" size="0.31 0.015 0.22" mass="10"/>
              <site name="bucket_lip" pos="0.62 0 -0.27" size="0.03"/>
              <site name="bucket_centre" pos="0.3 0 -0.05" size="0.03"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- hydrostatic drive: each wheel tracks the commanded speed (rad/s), torque-limited -->
    <velocity name="drive_rl" joint="wheel_rl" kv="600" ctrlrange="-5.2 5.2" forcerange="-1100 1100"/>
    <velocity name="drive_rr" joint="wheel_rr" kv="600" ctrlrange="-5.2 5.2" forcerange="-1100 1100"/>
    <velocity name="drive_fl" joint="wheel_fl" kv="600" ctrlrange="-5.2 5.2" forcerange="-1100 1100"/>
    <velocity name="drive_fr" joint="wheel_fr" kv="600" ctrlrange="-5.2 5.2" forcerange="-1100 1100"/>
    <!-- hydraulic cylinders: the valve sets a joint speed, integrated into a position the cylinder holds -->
    <intvelocity name="steer" joint="steer" kp="60000" ctrlrange="-0.58 0.58" actrange="-0.7 0.7" forcerange="-30000 30000"/>
    <intvelocity name="boom" joint="boom" kp="400000" ctrlrange="-0.4 0.4" actrange="-0.05 1.35" forcerange="-60000 60000"/>
    <intvelocity name="bucket" joint="bucket" kp="80000" ctrlrange="-0.8 0.8" actrange="-0.8 1.3" forcerange="-25000 25000"/>
    <intvelocity name="telescope" joint="telescope" kp="300000" ctrlrange="-0.3 0.3" actrange="0 0.6" forcerange="-50000 50000"/>
  </actuator>
</mujoco>
