<!--
  The desk scene shared by the ABB tasks: floor, desk (top surface at z = 0), lights and the fixed
  third-person camera that looks over the desk like the video demonstrations. The arm and the task
  props are attached to this spec with mujoco.MjSpec at build time.
-->
<mujoco model="abb_desk">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="640" offheight="480" azimuth="150" elevation="-25"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.28 0.3 0.32" width="256" height="256"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="8 8"/>
    <texture name="desk_tex" type="2d" builtin="flat" rgb1="0.72 0.62 0.48" width="64" height="64" random="0.08" mark="random" markrgb="0.68 0.58 0.45"/>
    <material name="desk_mat" texture="desk_tex" texrepeat="4 4" specular="0.1"/>
    <material name="leg_mat" rgba="0.3 0.3 0.32 1"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.85 0.88 0.92" rgb2="0.55 0.6 0.66" width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="key_light" pos="0.6 -0.6 1.6" dir="-0.3 0.3 -1" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <light name="fill_light" pos="-0.4 0.8 1.4" dir="0.2 -0.4 -1" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.05" material="floor_mat" contype="1" conaffinity="3"/>
    <body name="desk">
      <geom name="desk_top" type="box" pos="0.3 0 -0.02" size="0.45 0.5 0.02" material="desk_mat" contype="1" conaffinity="3" friction="0.5 0.005 0.0001"/>
      <geom name="desk_leg_0" type="box" pos="0.7 0.45 -0.39" size="0.025 0.025 0.35" material="leg_mat" contype="0" conaffinity="0"/>
      <geom name="desk_leg_1" type="box" pos="0.7 -0.45 -0.39" size="0.025 0.025 0.35" material="leg_mat" contype="0" conaffinity="0"/>
      <geom name="desk_leg_2" type="box" pos="-0.1 0.45 -0.39" size="0.025 0.025 0.35" material="leg_mat" contype="0" conaffinity="0"/>
      <geom name="desk_leg_3" type="box" pos="-0.1 -0.45 -0.39" size="0.025 0.025 0.35" material="leg_mat" contype="0" conaffinity="0"/>
    </body>
    <!-- third-person view from the front-right of the desk, facing the robot -->
    <camera name="desk_cam" pos="0.92 -0.42 0.5" xyaxes="0.5608 0.8279 0 -0.4194 0.2841 0.8622" fovy="50"/>
    <!-- straight-down view of the work area -->
    <camera name="top_cam" pos="0.4 0 1.0" xyaxes="0 -1 0 1 0 0" fovy="45"/>
  </worldbody>
</mujoco>
