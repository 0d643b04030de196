<!--
  Unitree Go2 with a passive mouth gripper, a back-mounted RGB-D camera and a hanging ball:
  the doggy-rt built-in simulation model. Written from primitives for doggy-rt from the public
  facts in shared/facts/go2.md (masses, inertias, CoMs, joint positions, axes, ranges, torque
  limits); no mesh and no third-party model file is used.

  Frames: base +x forward, +y left, +z up. Joint order in the file is the contract order
  (FL, FR, RL, RR; hip, thigh, calf). Hip CoMs are not in the facts and sit at the joint.
  Motor ctrlrange is the motor's torque limit; the backend additionally clamps to the
  simulation torque cap (30 N·m by default).
-->
<mujoco model="go2_doggybot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="elliptic" impratio="100"/>
  <size nconmax="100" njmax="600"/>

  <default>
    <joint armature="0.01" frictionloss="0.15" damping="0.1"/>
    <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01"/>
    <motor ctrllimited="true"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.022" condim="6" friction="0.7 0.02 0.01" rgba="0.15 0.15 0.15 1"/>
    </default>
    <default class="thigh">
      <geom type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065" rgba="0.6 0.6 0.65 1"/>
    </default>
    <default class="calf">
      <geom type="capsule" size="0.013" fromto="0.008 0 -0.04 0.0 0 -0.19" rgba="0.2 0.2 0.22 1"/>
    </default>
    <default class="hip">
      <joint axis="1 0 0" range="-1.0472 1.0472"/>
    </default>
    <default class="front_thigh">
      <joint axis="0 1 0" range="-1.5708 3.4907"/>
    </default>
    <default class="rear_thigh">
      <joint axis="0 1 0" range="-0.5236 4.5379"/>
    </default>
    <default class="knee">
      <joint axis="0 1 0" range="-2.7227 -0.8378"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.35 0.35 0.38" rgb2="0.45 0.45 0.48"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0"/>
  </asset>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="0" offsamples="0"/>
  </visual>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true" castshadow="false" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" condim="3" friction="0.8 0.02 0.01"/>

    <body name="base" pos="0 0 0.34">
      <freejoint name="base_free"/>
      <inertial pos="0.0211 0 -0.0054" mass="6.921" diaginertia="0.107 0.098 0.0245"/>
      <geom name="trunk" type="box" size="0.1881 0.04675 0.057" rgba="0.75 0.75 0.78 1"/>
      <!-- Head: the gripper is mounted in front of it, so the stock head (Menagerie: a
           cylinder r 0.05 at (0.285, 0, 0.01)) is modelled lower here, as the gripper's
           mount: the back camera must see over it into the mouth, as on DoggyBot. -->
      <geom name="head" type="box" size="0.045 0.04 0.025" pos="0.28 0 -0.03" rgba="0.75 0.75 0.78 1"/>
      <site name="imu" pos="-0.0256 0 0.0423" size="0.01" rgba="1 0 0 0.5"/>

      <!-- Passive mouth gripper: a cup open to the front, inner opening 4.8 x 4.8 cm
           (23 cm^2), 4 cm deep. Collision shape = the catching region. -->
      <geom name="mouth_back" type="box" size="0.002 0.028 0.028" pos="0.338 0 -0.01" rgba="0.9 0.5 0.1 1"/>
      <geom name="mouth_top" type="box" size="0.02 0.028 0.002" pos="0.36 0 0.016" rgba="0.9 0.5 0.1 1"/>
      <geom name="mouth_bottom" type="box" size="0.02 0.028 0.002" pos="0.36 0 -0.036" rgba="0.9 0.5 0.1 1"/>
      <geom name="mouth_left" type="box" size="0.02 0.002 0.024" pos="0.36 0.026 -0.01" rgba="0.9 0.5 0.1 1"/>
      <geom name="mouth_right" type="box" size="0.02 0.002 0.024" pos="0.36 -0.026 -0.01" rgba="0.9 0.5 0.1 1"/>
      <site name="mouth" pos="0.36 0 -0.01" size="0.005" rgba="0 0 1 0.5"/>

      <!-- D435i-like camera on a post on the back, 0.40 m behind and 0.15 m above the mouth,
           looking forward and 15 deg down. MuJoCo cameras look along -z with +y up. -->
      <geom name="camera_post" class="visual" type="box" size="0.015 0.045 0.04" pos="-0.04 0 0.095" rgba="0.1 0.1 0.1 1"/>
      <camera name="depth_camera" pos="-0.04 0 0.14" xyaxes="0 -1 0 0.2588 0 0.9659" fovy="58"/>

      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="0 0 0" mass="0.678" diaginertia="8.8e-4 6.0e-4 4.8e-4"/>
        <joint name="FL_hip_joint" class="hip"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" euler="1.5708 0 0" rgba="0.3 0.3 0.3 1"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.0037 -0.022 -0.033" mass="1.152" diaginertia="5.9e-3 5.8e-3 8.8e-4"/>
          <joint name="FL_thigh_joint" class="front_thigh"/>
          <geom name="FL_thigh" class="thigh"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.006 0 -0.141" mass="0.241" diaginertia="1.49e-3 1.46e-3 5.3e-5"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom name="FL_calf" class="calf"/>
            <geom name="FL_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FL_foot" pos="-0.002 0 -0.213" size="0.023" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="0 0 0" mass="0.678" diaginertia="8.8e-4 6.0e-4 4.8e-4"/>
        <joint name="FR_hip_joint" class="hip"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" euler="1.5708 0 0" rgba="0.3 0.3 0.3 1"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.0037 0.022 -0.033" mass="1.152" diaginertia="5.9e-3 5.8e-3 8.8e-4"/>
          <joint name="FR_thigh_joint" class="front_thigh"/>
          <geom name="FR_thigh" class="thigh"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.006 0 -0.141" mass="0.241" diaginertia="1.49e-3 1.46e-3 5.3e-5"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom name="FR_calf" class="calf"/>
            <geom name="FR_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="FR_foot" pos="-0.002 0 -0.213" size="0.023" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0 0 0" mass="0.678" diaginertia="8.8e-4 6.0e-4 4.8e-4"/>
        <joint name="RL_hip_joint" class="hip"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" euler="1.5708 0 0" rgba="0.3 0.3 0.3 1"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.0037 -0.022 -0.033" mass="1.152" diaginertia="5.9e-3 5.8e-3 8.8e-4"/>
          <joint name="RL_thigh_joint" class="rear_thigh"/>
          <geom name="RL_thigh" class="thigh"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.006 0 -0.141" mass="0.241" diaginertia="1.49e-3 1.46e-3 5.3e-5"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom name="RL_calf" class="calf"/>
            <geom name="RL_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RL_foot" pos="-0.002 0 -0.213" size="0.023" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0 0 0" mass="0.678" diaginertia="8.8e-4 6.0e-4 4.8e-4"/>
        <joint name="RR_hip_joint" class="hip"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" euler="1.5708 0 0" rgba="0.3 0.3 0.3 1"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.0037 0.022 -0.033" mass="1.152" diaginertia="5.9e-3 5.8e-3 8.8e-4"/>
          <joint name="RR_thigh_joint" class="rear_thigh"/>
          <geom name="RR_thigh" class="thigh"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.006 0 -0.141" mass="0.241" diaginertia="1.49e-3 1.46e-3 5.3e-5"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom name="RR_calf" class="calf"/>
            <geom name="RR_foot" class="foot" pos="-0.002 0 -0.213"/>
            <site name="RR_foot" pos="-0.002 0 -0.213" size="0.023" rgba="0 0 0 0"/>
          </body>
        </body>
      </body>
    </body>

    <!-- The ball: 4 cm diameter, 40 g, bright green (what perception looks for). -->
    <body name="ball" pos="0.8 0 0.5">
      <freejoint name="ball_free"/>
      <geom name="ball" type="sphere" size="0.02" mass="0.04" rgba="0.1 0.9 0.1 1" condim="3" friction="0.6 0.01 0.001"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FL_calf" joint="FL_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="FR_hip" joint="FR_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="FR_calf" joint="FR_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="RL_hip" joint="RL_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RL_calf" joint="RL_calf_joint" ctrlrange="-45.43 45.43"/>
    <motor name="RR_hip" joint="RR_hip_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" ctrlrange="-23.7 23.7"/>
    <motor name="RR_calf" joint="RR_calf_joint" ctrlrange="-45.43 45.43"/>
  </actuator>

  <sensor>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
  </sensor>
</mujoco>
