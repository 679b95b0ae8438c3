<!--
  Yaw (z) → pitch (y) → roll (x) camera gimbal, three ROBOTIS XL430-W250 servos at 11.1 V:
  configs/yaw-pitch-roll-xl430.toml. Gimbal lock at pitch ±90° (nadir).
  Units: SI (m, kg, s), angles in degrees in this file.

  Servo model (shared/reference/servo-physics.md): the firmware's P law on PWM against the
  DC motor's back-EMF line is exactly
      τ = clip(kp·(act − q) + bias, ±τs) − b·q̇,   kp = 5.16 N·m/rad, τs = 1.4 N·m, b = 0.235 (+ the D gain 4000)
  The actuator is an integrator (act = position trajectory, ctrl = its rate) so a profile
  runs in C between host writes; World (world.py) rewrites kp/kd/bias/forcerange from each
  servo's registers. Joint damping 0.24 = back-EMF 0.235 + ~0.005 mechanical; World removes
  the back-EMF part while torque is off (open motor: the joint is back-drivable).

  Joint frames: at zero angle every body frame is aligned with the base, so the payload
  orientation is R = Rz(yaw)·Ry(pitch)·Rx(roll) (the config's FK with direction 1, zero 0).
  Joint ranges are hard stops 5° outside the config's limits (yaw is multi-turn ±540°).
  No contacts inside the gimbal (parts touch at the horns).
  Camera payload: 150 g body + 30 g lens, ~16 mm in front of the pitch axis (imbalance).
  Horn positions on the cases are approximate.
-->
<mujoco model="yaw_pitch_roll_xl430">
  <compiler angle="degree" autolimits="true"/>
  <!-- no contacts at all: the gimbal's parts never collide (joint ranges are the hard stops) and it
       cannot reach the floor; skipping collision detection makes every step ~13 % cheaper -->
  <option timestep="0.001" integrator="implicitfast">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.1 0.15 0.25" width="32" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1=".25 .3 .35" rgb2=".35 .4 .45" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
    <material name="servo" rgba="0.12 0.12 0.12 1"/>
    <material name="alu" rgba="0.75 0.75 0.8 1"/>
    <material name="cam" rgba="0.8 0.3 0.2 1"/>
    <material name="glass" rgba="0.2 0.3 0.6 1"/>
  </asset>

  <default>
    <default class="xl430">
      <joint type="hinge" damping="0.24" armature="0.005" frictionloss="0.03" limited="true"/>
      <general dyntype="integrator" gaintype="fixed" biastype="affine" gainprm="5.16" biasprm="0 -5.16 0"
               forcelimited="true" forcerange="-1.4 1.4" ctrllimited="false" actlimited="false"/>
      <default class="xl430_case">
        <geom type="box" size="0.01425 0.02325 0.017" mass="0.0572" material="servo"/>
      </default>
    </default>
    <default class="bracket">
      <geom type="box" material="alu" mass="0.02"/>
    </default>
    <geom contype="0" conaffinity="0"/>
  </default>

  <worldbody>
    <light pos="0.3 -0.3 0.8" dir="-0.3 0.3 -0.8" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="2 2 0.01" material="grid"/>
    <!-- scenery for the payload camera: coloured posts around the gimbal (no physics) -->
    <geom name="post_x" type="box" size="0.04 0.04 0.2" pos="1.2 0 0.2" rgba="0.9 0.2 0.2 1"/>
    <geom name="post_y" type="box" size="0.04 0.04 0.2" pos="0 1.2 0.2" rgba="0.2 0.8 0.2 1"/>
    <geom name="post_-x" type="box" size="0.04 0.04 0.2" pos="-1.2 0 0.2" rgba="0.9 0.8 0.2 1"/>
    <geom name="post_-y" type="box" size="0.04 0.04 0.2" pos="0 -1.2 0.2" rgba="0.2 0.3 0.9 1"/>
    <camera name="overview" pos="0.30 -0.30 0.28" mode="targetbody" target="pitch_link" fovy="45"/>

    <body name="base" pos="0 0 0">
      <geom class="bracket" type="cylinder" size="0.05 0.004" pos="0 0 0.004" mass="0.1"/>
      <geom class="bracket" size="0.015 0.015 0.035" pos="0 0 0.04" mass="0.05"/>
      <geom class="xl430_case" pos="0 0.01 0.083"/>

      <body name="yaw_link" pos="0 0 0.100">
        <joint name="yaw" class="xl430" axis="0 0 1" range="-545 545"/>
        <geom class="bracket" size="0.02 0.02 0.002" pos="0 0 0.002"/>
        <geom class="bracket" size="0.012 0.03 0.002" pos="0 -0.03 0.004"/>
        <geom class="bracket" size="0.012 0.002 0.042" pos="0 -0.062 0.044"/>
        <!-- pitch servo: horn axis along +y, horn at (0, -0.034, 0.08) -->
        <geom class="xl430_case" pos="0 -0.045 0.08" euler="-90 0 0"/>

        <body name="pitch_link" pos="0 -0.034 0.08">
          <joint name="pitch" class="xl430" axis="0 1 0" range="-50 140"/>
          <geom class="bracket" size="0.012 0.002 0.012" pos="0 0.002 0"/>
          <geom class="bracket" size="0.015 0.002 0.012" pos="-0.015 0.004 0"/>
          <geom class="bracket" size="0.002 0.016 0.012" pos="-0.03 0.02 0"/>
          <!-- roll servo: horn axis along +x, horn at (0, 0.034, 0) -->
          <geom class="xl430_case" pos="-0.017 0.034 0" euler="0 90 0"/>

          <body name="roll_link" pos="0 0.034 0">
            <joint name="roll" class="xl430" axis="1 0 0" range="-95 95"/>
            <geom class="bracket" size="0.002 0.018 0.018" pos="0.002 0 0"/>
            <!-- camera payload: 150 g body (35 x 60 x 40 mm) and a 30 g lens, looking along +x -->
            <geom name="camera_body" type="box" size="0.0175 0.03 0.02" pos="0.04 0 0" mass="0.150" material="cam"/>
            <geom name="lens" type="cylinder" size="0.012 0.01" pos="0.0675 0 0" euler="0 90 0" mass="0.03" material="glass"/>
            <site name="payload" pos="0.0775 0 0" size="0.004"/>
            <camera name="payload_cam" pos="0.0785 0 0" xyaxes="0 -1 0 0 0 1" fovy="60"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="yaw" class="xl430" joint="yaw"/>
    <general name="pitch" class="xl430" joint="pitch"/>
    <general name="roll" class="xl430" joint="roll"/>
  </actuator>

  <sensor>
    <jointpos name="yaw_pos" joint="yaw"/>
    <jointpos name="pitch_pos" joint="pitch"/>
    <jointpos name="roll_pos" joint="roll"/>
    <jointvel name="yaw_vel" joint="yaw"/>
    <jointvel name="pitch_vel" joint="pitch"/>
    <jointvel name="roll_vel" joint="roll"/>
    <actuatorfrc name="yaw_frc" actuator="yaw"/>
    <actuatorfrc name="pitch_frc" actuator="pitch"/>
    <actuatorfrc name="roll_frc" actuator="roll"/>
    <framequat name="payload_quat" objtype="site" objname="payload"/>
    <gyro name="payload_gyro" site="payload"/>
  </sensor>
</mujoco>
