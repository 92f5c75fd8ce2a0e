<mujoco model="atrias">
  <compiler angle="radian"/>

  <option timestep="0.001" integrator="implicitfast" iterations="20" ls_iterations="10"/>

  <size memory="2M"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/>
  </visual>

  <default>
    <joint armature="0.001"/>
    <geom contype="0" conaffinity="0" rgba="0.55 0.57 0.62 1"/>
    <default class="link">
      <joint axis="0 1 0" limited="true"/>
    </default>
    <default class="rotor">
      <joint armature="3.75" damping="2.5" frictionloss="12.5" axis="0 1 0" limited="false"/>
      <geom size="0.06 0.02 0" type="cylinder" rgba="0.2 0.2 0.25 1"/>
    </default>
    <default class="motor">
      <general nsample="8" delay="0.001" ctrlrange="-699 699" forcerange="-699 699"/>
    </default>
    <default class="spring"/>
  </default>

  <asset>
    <texture type="2d" colorspace="auto" name="grid" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77" width="512" height="512"/>
    <material name="grid" texture="grid" texuniform="true"/>
  </asset>

  <worldbody>
    <geom name="floor" size="0 0 0.05" type="plane" material="grid"/>
    <light pos="0 -3 4" dir="0 0.6 -0.8" type="directional"/>
    <body name="boom_yaw" pos="0 1.8161 0.93">
      <joint name="boom_yaw"/>
      <geom name="yaw_shaft" size="0.05 0.45" pos="0 0 -0.45" type="cylinder" rgba="0.3 0.3 0.3 1" mass="12.89"/>
      <camera name="side" quat="0.707107 0.707107 0 0" pos="0 -5.8 0" fovy="40"/>
      <body name="boom_tube">
        <joint name="boom_pitch" range="-0.6 0.6" axis="1 0 0"/>
        <geom name="tube" size="0.025 0.90805" pos="0 -0.90805 0" quat="0.707107 -0.707107 0 0" type="capsule" rgba="0.35 0.35 0.4 1" mass="4.49"/>
        <body name="torso" pos="0 -1.8161 0">
          <inertial pos="0 0 0.58" mass="21.9" diaginertia="1.5 1.5 2.2"/>
          <joint name="torso_pitch" axis="0 1 0"/>
          <geom name="torso" size="0.12 0.1 0.25" pos="0 0 0.2" type="box" rgba="0.75 0.45 0.2 1" mass="0"/>
          <site name="imu" pos="0 0 0.58"/>
          <body name="hip_left" pos="0 -0.18 0">
            <inertial pos="0 0 0" mass="17.98" diaginertia="0.2 0.2 0.2"/>
            <geom name="hip_left" size="0.11 0.06" quat="0.707105 0.707108 0 0" type="cylinder" rgba="0.3 0.3 0.35 1" mass="0"/>
            <body name="rotor_a_left" childclass="rotor">
              <joint name="rotor_a_left" damping="0" frictionloss="0"/>
              <geom quat="0.707105 0.707108 0 0" mass="0.01"/>
            </body>
            <body name="rotor_b_left" childclass="rotor">
              <joint name="rotor_b_left" damping="0" frictionloss="0"/>
              <geom quat="0.707105 0.707108 0 0" mass="0.01"/>
            </body>
            <body name="thigh_left" childclass="link">
              <inertial pos="0 0 -0.22" mass="1.15" diaginertia="0.025 0.025 0.001"/>
              <joint name="thigh_left" range="-1.6 1.6"/>
              <geom name="thigh_left" size="0.02 0.25" pos="0 0 -0.25" type="capsule" mass="0"/>
              <body name="shin_left" pos="0 0 -0.5">
                <inertial pos="0 0 -0.27" mass="1.19" diaginertia="0.03 0.03 0.001"/>
                <joint name="knee_left" range="0.4 2.4"/>
                <geom name="shin_left" size="0.018 0.25" pos="0 0 -0.25" type="capsule" mass="0"/>
                <geom name="foot_left" size="0.02" pos="0 0 -0.5" rgba="0.1 0.1 0.1 1" mass="0"/>
                <site name="foot_left" size="0.03" pos="0 0 -0.5"/>
              </body>
            </body>
          </body>
          <body name="hip_right" pos="0 0.18 0">
            <inertial pos="0 0 0" mass="17.98" diaginertia="0.2 0.2 0.2"/>
            <geom name="hip_right" size="0.11 0.06" quat="0.707105 0.707108 0 0" type="cylinder" rgba="0.3 0.3 0.35 1" mass="0"/>
            <body name="rotor_a_right" childclass="rotor">
              <joint name="rotor_a_right" damping="0" frictionloss="0"/>
              <geom quat="0.707105 0.707108 0 0" mass="0.01"/>
            </body>
            <body name="rotor_b_right" childclass="rotor">
              <joint name="rotor_b_right" damping="0" frictionloss="0"/>
              <geom quat="0.707105 0.707108 0 0" mass="0.01"/>
            </body>
            <body name="thigh_right" childclass="link">
              <inertial pos="0 0 -0.22" mass="1.15" diaginertia="0.025 0.025 0.001"/>
              <joint name="thigh_right" range="-1.6 1.6"/>
              <geom name="thigh_right" size="0.02 0.25" pos="0 0 -0.25" type="capsule" rgba="0.45 0.5 0.6 1" mass="0"/>
              <body name="shin_right" pos="0 0 -0.5">
                <inertial pos="0 0 -0.27" mass="1.19" diaginertia="0.03 0.03 0.001"/>
                <joint name="knee_right" range="0.4 2.4"/>
                <geom name="shin_right" size="0.018 0.25" pos="0 0 -0.25" type="capsule" rgba="0.45 0.5 0.6 1" mass="0"/>
                <geom name="foot_right" size="0.02" pos="0 0 -0.5" rgba="0.1 0.1 0.1 1" mass="0"/>
                <site name="foot_right" size="0.03" pos="0 0 -0.5"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="floor" geom2="foot_left" name="ground_left" friction="0.9 0.9" solref="-2000 -100" solreffriction="-1000 -70"/>
    <pair geom1="floor" geom2="foot_right" name="ground_right" friction="0.9 0.9" solref="-2000 -100" solreffriction="-1000 -70"/>
  </contact>

  <tendon>
    <fixed name="spring_a_left" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_a_left" coef="1"/>
      <joint joint="thigh_left" coef="-1"/>
    </fixed>
    <fixed name="spring_b_left" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_b_left" coef="1"/>
      <joint joint="thigh_left" coef="-1"/>
      <joint joint="knee_left" coef="-1"/>
    </fixed>
    <fixed name="spring_a_right" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_a_right" coef="1"/>
      <joint joint="thigh_right" coef="-1"/>
    </fixed>
    <fixed name="spring_b_right" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_b_right" coef="1"/>
      <joint joint="thigh_right" coef="-1"/>
      <joint joint="knee_right" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <general name="motor_a_left" class="motor" joint="rotor_a_left" nsample="0" delay="0"/>
    <general name="motor_b_left" class="motor" joint="rotor_b_left" nsample="0" delay="0"/>
    <general name="motor_a_right" class="motor" joint="rotor_a_right" nsample="0" delay="0"/>
    <general name="motor_b_right" class="motor" joint="rotor_b_right" nsample="0" delay="0"/>
  </actuator>

  <sensor>
    <subtreecom body="torso" name="com"/>
    <subtreelinvel body="torso" name="com_vel"/>
    <framepos objtype="site" objname="foot_left" name="foot_left"/>
    <framepos objtype="site" objname="foot_right" name="foot_right"/>
    <touch site="foot_left" name="grf_left"/>
    <touch site="foot_right" name="grf_right"/>
  </sensor>
</mujoco>
