<!--
  Jueying quadruped (40 kg), authored for mela from the paper's table S2 and the facts in
  robots/jueying/README.md. No official model exists; masses and inertias are estimates.

  Actuation: each joint has a PD impedance servo inside mj_step (Kp 700 Nm/rad, Kd 10 Nms/rad,
  table S6) acting on an *integrated* reference: the actuator activation `act` is the joint
  position reference (rad, limited to the action bounds) and `ctrl` is its rate (rad/s, limited
  to the rated joint speed of 13 rad/s). Setting ctrl = (q_target - act) / T once per 40 ms policy
  step therefore gives a linearly interpolated, speed-limited reference at the 1 kHz physics rate,
  with no Python in the inner loop. Torque is clamped to the peak torques of table S2.

  Collision bits: robot geoms contype=1 conaffinity=2 (no self-collision); world geoms
  (floor, terrain, free objects) contype=2 conaffinity=3.
-->
<mujoco model="jueying">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="pyramidal"/>

  <default>
    <default class="jueying">
      <joint damping="0.1" armature="0.02" frictionloss="0.1"/>
      <geom contype="1" conaffinity="2" condim="3" friction="1.0 0.02 0.001" rgba="0.25 0.27 0.30 1"/>
      <default class="hipx"><joint axis="1 0 0" range="-0.4363 0.4363"/></default>
      <default class="hipy"><joint axis="0 -1 0" range="-2.7751 0.5061"/></default>
      <default class="knee"><joint axis="0 -1 0" range="0.6458 2.8623"/></default>
      <default class="hip"><geom type="cylinder" size="0.05" rgba="0.55 0.57 0.60 1"/></default>
      <default class="thigh"><geom type="capsule" size="0.03"/></default>
      <default class="shank"><geom type="capsule" size="0.018" rgba="0.55 0.57 0.60 1"/></default>
      <default class="foot"><geom type="sphere" size="0.025" rgba="0.1 0.1 0.1 1"/></default>
      <default class="pd">
        <general dyntype="integrator" gaintype="fixed" gainprm="700" biastype="affine"
                 biasprm="0 -700 -10" ctrlrange="-13 13" actlimited="true" forcelimited="true"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.49" childclass="jueying">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="24.0" diaginertia="0.12 0.55 0.51"/>
      <geom name="trunk_geom" type="box" size="0.425 0.15 0.15" rgba="0.85 0.45 0.1 1"/>
      <site name="imu" pos="0 0 0" size="0.02"/>

      <body name="FL_hip" pos="0.33 0.08 0">
        <inertial pos="0 0.05 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="FL_HipX" class="hipx"/>
        <geom name="FL_hip_geom" class="hip" fromto="0 0.07 0 0 0.15 0"/>
        <body name="FL_thigh" pos="0 0.12 0">
          <inertial pos="0 0 -0.05" mass="2.4" diaginertia="0.015 0.015 0.002"/>
          <joint name="FL_HipY" class="hipy"/>
          <geom name="FL_thigh_geom" class="thigh" fromto="0 0 0 0 0 -0.33"/>
          <body name="FL_shank" pos="0 0 -0.33">
            <inertial pos="0 0 -0.15" mass="0.6" diaginertia="0.006 0.006 0.0003"/>
            <joint name="FL_Knee" class="knee"/>
            <geom name="FL_shank_geom" class="shank" fromto="0 0 0 0 0 -0.30"/>
            <geom name="FL_foot" class="foot" pos="0 0 -0.34"/>
            <site name="FL_foot_site" pos="0 0 -0.34" size="0.01"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.33 -0.08 0">
        <inertial pos="0 -0.05 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="FR_HipX" class="hipx"/>
        <geom name="FR_hip_geom" class="hip" fromto="0 -0.07 0 0 -0.15 0"/>
        <body name="FR_thigh" pos="0 -0.12 0">
          <inertial pos="0 0 -0.05" mass="2.4" diaginertia="0.015 0.015 0.002"/>
          <joint name="FR_HipY" class="hipy"/>
          <geom name="FR_thigh_geom" class="thigh" fromto="0 0 0 0 0 -0.33"/>
          <body name="FR_shank" pos="0 0 -0.33">
            <inertial pos="0 0 -0.15" mass="0.6" diaginertia="0.006 0.006 0.0003"/>
            <joint name="FR_Knee" class="knee"/>
            <geom name="FR_shank_geom" class="shank" fromto="0 0 0 0 0 -0.30"/>
            <geom name="FR_foot" class="foot" pos="0 0 -0.34"/>
            <site name="FR_foot_site" pos="0 0 -0.34" size="0.01"/>
          </body>
        </body>
      </body>
      <body name="HL_hip" pos="-0.33 0.08 0">
        <inertial pos="0 0.05 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="HL_HipX" class="hipx"/>
        <geom name="HL_hip_geom" class="hip" fromto="0 0.07 0 0 0.15 0"/>
        <body name="HL_thigh" pos="0 0.12 0">
          <inertial pos="0 0 -0.05" mass="2.4" diaginertia="0.015 0.015 0.002"/>
          <joint name="HL_HipY" class="hipy"/>
          <geom name="HL_thigh_geom" class="thigh" fromto="0 0 0 0 0 -0.33"/>
          <body name="HL_shank" pos="0 0 -0.33">
            <inertial pos="0 0 -0.15" mass="0.6" diaginertia="0.006 0.006 0.0003"/>
            <joint name="HL_Knee" class="knee"/>
            <geom name="HL_shank_geom" class="shank" fromto="0 0 0 0 0 -0.30"/>
            <geom name="HL_foot" class="foot" pos="0 0 -0.34"/>
            <site name="HL_foot_site" pos="0 0 -0.34" size="0.01"/>
          </body>
        </body>
      </body>
      <body name="HR_hip" pos="-0.33 -0.08 0">
        <inertial pos="0 -0.05 0" mass="1.0" diaginertia="0.0015 0.0015 0.0015"/>
        <joint name="HR_HipX" class="hipx"/>
        <geom name="HR_hip_geom" class="hip" fromto="0 -0.07 0 0 -0.15 0"/>
        <body name="HR_thigh" pos="0 -0.12 0">
          <inertial pos="0 0 -0.05" mass="2.4" diaginertia="0.015 0.015 0.002"/>
          <joint name="HR_HipY" class="hipy"/>
          <geom name="HR_thigh_geom" class="thigh" fromto="0 0 0 0 0 -0.33"/>
          <body name="HR_shank" pos="0 0 -0.33">
            <inertial pos="0 0 -0.15" mass="0.6" diaginertia="0.006 0.006 0.0003"/>
            <joint name="HR_Knee" class="knee"/>
            <geom name="HR_shank_geom" class="shank" fromto="0 0 0 0 0 -0.30"/>
            <geom name="HR_foot" class="foot" pos="0 0 -0.34"/>
            <site name="HR_foot_site" pos="0 0 -0.34" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="FL_HipX" joint="FL_HipX" class="pd" actrange="-0.5236 0.5236" forcerange="-75 75"/>
    <general name="FL_HipY" joint="FL_HipY" class="pd" actrange="-2.7925 0.3491" forcerange="-75 75"/>
    <general name="FL_Knee" joint="FL_Knee" class="pd" actrange="0.6981 2.7925" forcerange="-110 110"/>
    <general name="FR_HipX" joint="FR_HipX" class="pd" actrange="-0.5236 0.5236" forcerange="-75 75"/>
    <general name="FR_HipY" joint="FR_HipY" class="pd" actrange="-2.7925 0.3491" forcerange="-75 75"/>
    <general name="FR_Knee" joint="FR_Knee" class="pd" actrange="0.6981 2.7925" forcerange="-110 110"/>
    <general name="HL_HipX" joint="HL_HipX" class="pd" actrange="-0.5236 0.5236" forcerange="-75 75"/>
    <general name="HL_HipY" joint="HL_HipY" class="pd" actrange="-2.7925 0.3491" forcerange="-75 75"/>
    <general name="HL_Knee" joint="HL_Knee" class="pd" actrange="0.6981 2.7925" forcerange="-110 110"/>
    <general name="HR_HipX" joint="HR_HipX" class="pd" actrange="-0.5236 0.5236" forcerange="-75 75"/>
    <general name="HR_HipY" joint="HR_HipY" class="pd" actrange="-2.7925 0.3491" forcerange="-75 75"/>
    <general name="HR_Knee" joint="HR_Knee" class="pd" actrange="0.6981 2.7925" forcerange="-110 110"/>
  </actuator>

  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <velocimeter name="imu_vel" site="imu"/>
  </sensor>
</mujoco>
