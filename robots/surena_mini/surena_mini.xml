<!--
  SURENA-Mini-like kid-size humanoid, authored for pushlab from Table I of
  Shafiee-Ashtiani et al., "Push Recovery of a Position-Controlled Humanoid
  Robot Based on Capture Point Feedback Control":
    height 0.53 m, CoM height 0.35 m, total mass 3.6 kg, foot 0.15 x 0.08 m,
    each arm 0.4 kg, 23 actuated joints.
  The 23 joints: 6 per leg (hip yaw, hip roll, hip pitch, knee, ankle pitch,
  ankle roll), 3 per arm (shoulder pitch, shoulder roll, elbow) plus a wrist
  yaw, a waist yaw and a head pan/tilt.

  Axis conventions (all joints, both sides): pitch joints turn about +y,
  roll joints about +x, yaw joints about +z, so a joint's sign does not
  depend on the side.

  Servos: every joint is a Dynamixel MX-28-class servo (MX-28AR, 12 V):
    stall torque 2.5 N*m       -> forcerange +-2.5
    no-load speed 55 rpm = 5.8 rad/s; the DC motor's torque-speed line is
      modelled as joint damping tau_stall / w_noload = 0.43 N*m*s/rad, so the
      joint cannot move faster than 5.8 rad/s at full torque
    gear ratio 193:1          -> reflected rotor inertia (armature) 0.01 kg*m^2
    position P gain           -> kp 24 N*m/rad (full stall torque at ~6 deg of error)
    gearbox friction          -> frictionloss 0.02 N*m
  The servo's speed limit therefore comes from physics, not from a clamp.
  Masses are on the collision geoms; inertias follow from the geoms.
-->
<mujoco model="surena_mini">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <joint damping="0.43" armature="0.01" frictionloss="0.02"/>
    <position kp="24" forcerange="-2.5 2.5"/>
    <!-- robot geoms collide with the world (floor, push ball), never with each other -->
    <geom contype="2" conaffinity="1" condim="3" friction="0.9 0.02 0.001" rgba="0.75 0.75 0.78 1"/>
    <default class="servo">
      <geom rgba="0.15 0.15 0.17 1"/>
    </default>
    <default class="sole">
      <geom type="box" rgba="0.9 0.45 0.1 1" friction="1.0 0.02 0.001" solref="0.004 1"/>
    </default>
  </default>

  <worldbody>
    <body name="pelvis" pos="0 0 0.30">
      <freejoint name="root"/>
      <geom name="pelvis" type="box" size="0.04 0.07 0.015" pos="0 0 0.005" mass="0.10" class="servo"/>

      <!-- upper body: waist yaw, torso with battery and PC, IMU -->
      <body name="torso" pos="0 0 0.02">
        <joint name="waist_yaw" axis="0 0 1" range="-1.0 1.0"/>
        <geom name="torso" type="box" size="0.045 0.075 0.065" pos="0.0 0 0.085" mass="0.95"/>
        <geom name="battery" type="box" size="0.03 0.05 0.02" pos="-0.01 0 0.14" mass="0.73" class="servo"/>
        <site name="imu" pos="0 0 0.09" size="0.01"/>
        <site name="push_point" pos="0 0 0.10" size="0.01"/>

        <body name="head_pan_link" pos="0 0 0.145">
          <joint name="head_pan" axis="0 0 1" range="-1.5 1.5"/>
          <geom type="cylinder" size="0.012 0.01" pos="0 0 0.01" mass="0.03" class="servo"/>
          <body name="head" pos="0 0 0.02">
            <joint name="head_tilt" axis="0 1 0" range="-0.8 0.8"/>
            <geom name="head" type="box" size="0.035 0.04 0.0275" pos="0 0 0.0275" mass="0.17"/>
          </body>
        </body>

        <!-- left arm: shoulder pitch, shoulder roll, elbow pitch, wrist yaw; 0.4 kg -->
        <body name="l_shoulder_link" pos="0 0.09 0.12">
          <joint name="l_shoulder_pitch" axis="0 1 0" range="-3.0 3.0"/>
          <geom type="box" size="0.018 0.015 0.018" mass="0.08" class="servo"/>
          <body name="l_upper_arm" pos="0 0.015 0">
            <joint name="l_shoulder_roll" axis="1 0 0" range="-0.3 2.5"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.09" size="0.016" mass="0.16"/>
            <body name="l_forearm" pos="0 0 -0.09">
              <joint name="l_elbow" axis="0 1 0" range="-2.2 0.1"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.014" mass="0.10"/>
              <body name="l_hand" pos="0 0 -0.08">
                <joint name="l_wrist_yaw" axis="0 0 1" range="-1.5 1.5"/>
                <geom type="box" size="0.012 0.02 0.025" pos="0 0 -0.025" mass="0.06" class="servo"/>
              </body>
            </body>
          </body>
        </body>

        <!-- right arm, mirrored -->
        <body name="r_shoulder_link" pos="0 -0.09 0.12">
          <joint name="r_shoulder_pitch" axis="0 1 0" range="-3.0 3.0"/>
          <geom type="box" size="0.018 0.015 0.018" mass="0.08" class="servo"/>
          <body name="r_upper_arm" pos="0 -0.015 0">
            <joint name="r_shoulder_roll" axis="1 0 0" range="-2.5 0.3"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.09" size="0.016" mass="0.16"/>
            <body name="r_forearm" pos="0 0 -0.09">
              <joint name="r_elbow" axis="0 1 0" range="-2.2 0.1"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.014" mass="0.10"/>
              <body name="r_hand" pos="0 0 -0.08">
                <joint name="r_wrist_yaw" axis="0 0 1" range="-1.5 1.5"/>
                <geom type="box" size="0.012 0.02 0.025" pos="0 0 -0.025" mass="0.06" class="servo"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- left leg: hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll -->
      <body name="l_hip_yaw_link" pos="0 0.05 0">
        <joint name="l_hip_yaw" axis="0 0 1" range="-0.8 0.8"/>
        <geom type="box" size="0.015 0.015 0.01" pos="0 0 -0.01" mass="0.03" class="servo"/>
        <body name="l_hip_roll_link" pos="0 0 -0.025">
          <joint name="l_hip_roll" axis="1 0 0" range="-0.4 0.6"/>
          <geom type="box" size="0.025 0.018 0.018" mass="0.10" class="servo"/>
          <body name="l_thigh" pos="0 0 0">
            <joint name="l_hip_pitch" axis="0 1 0" range="-1.7 0.6"/>
            <geom type="capsule" fromto="0 0 -0.015 0 0 -0.105" size="0.018" mass="0.07"/>
            <body name="l_shank" pos="0 0 -0.12">
              <joint name="l_knee" axis="0 1 0" range="-0.05 2.2"/>
              <geom type="capsule" fromto="0 0 -0.015 0 0 -0.105" size="0.016" mass="0.06"/>
              <body name="l_ankle_link" pos="0 0 -0.12">
                <joint name="l_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <geom type="box" size="0.02 0.018 0.015" mass="0.07" class="servo"/>
                <body name="l_foot" pos="0 0 0">
                  <joint name="l_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <geom name="l_sole" class="sole" size="0.075 0.04 0.005" pos="0.002 0 -0.03" mass="0.08"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- right leg, mirrored -->
      <body name="r_hip_yaw_link" pos="0 -0.05 0">
        <joint name="r_hip_yaw" axis="0 0 1" range="-0.8 0.8"/>
        <geom type="box" size="0.015 0.015 0.01" pos="0 0 -0.01" mass="0.03" class="servo"/>
        <body name="r_hip_roll_link" pos="0 0 -0.025">
          <joint name="r_hip_roll" axis="1 0 0" range="-0.6 0.4"/>
          <geom type="box" size="0.025 0.018 0.018" mass="0.10" class="servo"/>
          <body name="r_thigh" pos="0 0 0">
            <joint name="r_hip_pitch" axis="0 1 0" range="-1.7 0.6"/>
            <geom type="capsule" fromto="0 0 -0.015 0 0 -0.105" size="0.018" mass="0.07"/>
            <body name="r_shank" pos="0 0 -0.12">
              <joint name="r_knee" axis="0 1 0" range="-0.05 2.2"/>
              <geom type="capsule" fromto="0 0 -0.015 0 0 -0.105" size="0.016" mass="0.06"/>
              <body name="r_ankle_link" pos="0 0 -0.12">
                <joint name="r_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <geom type="box" size="0.02 0.018 0.015" mass="0.07" class="servo"/>
                <body name="r_foot" pos="0 0 0">
                  <joint name="r_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <geom name="r_sole" class="sole" size="0.075 0.04 0.005" pos="0.002 0 -0.03" mass="0.08"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="waist_yaw" joint="waist_yaw"/>
    <position name="head_pan" joint="head_pan"/>
    <position name="head_tilt" joint="head_tilt"/>
    <position name="l_shoulder_pitch" joint="l_shoulder_pitch"/>
    <position name="l_shoulder_roll" joint="l_shoulder_roll"/>
    <position name="l_elbow" joint="l_elbow"/>
    <position name="l_wrist_yaw" joint="l_wrist_yaw"/>
    <position name="r_shoulder_pitch" joint="r_shoulder_pitch"/>
    <position name="r_shoulder_roll" joint="r_shoulder_roll"/>
    <position name="r_elbow" joint="r_elbow"/>
    <position name="r_wrist_yaw" joint="r_wrist_yaw"/>
    <position name="l_hip_yaw" joint="l_hip_yaw"/>
    <position name="l_hip_roll" joint="l_hip_roll"/>
    <position name="l_hip_pitch" joint="l_hip_pitch"/>
    <position name="l_knee" joint="l_knee"/>
    <position name="l_ankle_pitch" joint="l_ankle_pitch"/>
    <position name="l_ankle_roll" joint="l_ankle_roll"/>
    <position name="r_hip_yaw" joint="r_hip_yaw"/>
    <position name="r_hip_roll" joint="r_hip_roll"/>
    <position name="r_hip_pitch" joint="r_hip_pitch"/>
    <position name="r_knee" joint="r_knee"/>
    <position name="r_ankle_pitch" joint="r_ankle_pitch"/>
    <position name="r_ankle_roll" joint="r_ankle_roll"/>
  </actuator>

  <sensor>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
  </sensor>
</mujoco>
