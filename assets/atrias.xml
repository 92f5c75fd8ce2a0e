<!--
  ATRIAS-like planar biped on a boom: the `hardware` fidelity level and the single source of the
  robot. The cheaper levels (`simple_gears`, `no_boom`) are derived from this file with
  mujoco.MjSpec in dogbo/sim/robot.py; nothing here is duplicated elsewhere.

  Frames: the robot walks along +x, z is up, the pitch axis of every hinge is +y (a positive angle
  leans the torso forward and swings a leg backward). The boom pivot stands at the origin; its tube
  points along -y, so boom yaw carries the robot along +x on a circle of radius 1.8161 m.

  Leg kinematics (ATRIAS pantograph, serial equivalent): thigh hinge (absolute angle of motor A's
  segment) and knee hinge (shin relative to thigh), so the shin's absolute angle is motor B's
  segment angle. Leg length = 2 * 0.5 * cos(knee / 2), leg angle = thigh + knee / 2. The four-bar
  link (0.46 kg) is lumped into the thigh and the lower leg (0.44 kg) into the shin.

  Series-elastic actuators: each motor drives a rotor hinge that carries the reflected rotor
  inertia (armature 1.5e-3 * 50^2 = 3.75 kg m^2) and the gear friction after the gearbox
  (Coulomb 0.2 N m and viscous 0.001 N m s/rad per motor, reflected x50 and x50^2); a fixed tendon
  of stiffness 3500 N m/rad is the spring between rotor and link. Motor torque (output side) is
  limited to 699 N m; commands reach the motor after a 2 ms transport delay.
-->
<mujoco model="atrias">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="pyramidal" iterations="20" ls_iterations="10">
    <flag energy="disable"/>
  </option>
  <size memory="2M"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.55 0.57 0.62 1"/>
    <joint damping="0" armature="0.001"/>
    <default class="link">
      <joint type="hinge" axis="0 1 0" limited="true"/>
    </default>
    <default class="rotor">
      <!-- reflected rotor inertia and gear friction (hardware level) -->
      <joint type="hinge" axis="0 1 0" armature="3.75" frictionloss="12.5" damping="2.5" limited="false"/>
      <geom type="cylinder" size="0.06 0.02" euler="1.5708 0 0" mass="0.01" rgba="0.2 0.2 0.25 1"/>
    </default>
    <default class="motor">
      <motor ctrlrange="-699 699" forcerange="-699 699" nsample="8" delay="0.001"/>
    </default>
    <default class="spring">
      <tendon/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>

  <worldbody>
    <light pos="0 -3 4" dir="0 0.6 -0.8" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid"/>

    <!-- boom: yaw shaft at the pivot, tube with counterweight; the robot hangs at the tube's end -->
    <body name="boom_yaw" pos="0 1.8161 0.93">
      <joint name="boom_yaw" type="hinge" axis="0 0 1" damping="0"/>
      <!-- side view that turns with the boom, so it always looks at the sagittal plane -->
      <camera name="side" pos="0 -5.8 0.0" xyaxes="1 0 0 0 0 1" fovy="40"/>
      <geom name="yaw_shaft" type="cylinder" size="0.05 0.45" pos="0 0 -0.45" mass="12.89" rgba="0.3 0.3 0.3 1"/>
      <body name="boom_tube">
        <joint name="boom_pitch" type="hinge" axis="1 0 0" range="-0.6 0.6" damping="0"/>
        <geom name="tube" type="capsule" fromto="0 0 0 0 -1.8161 0" size="0.025" mass="4.49" rgba="0.35 0.35 0.4 1"/>
        <body name="torso" pos="0 -1.8161 0">
          <joint name="torso_pitch" type="hinge" axis="0 1 0" damping="0"/>
          <inertial pos="0 0 0.58" mass="21.9" diaginertia="1.5 1.5 2.2"/>
          <geom name="torso" type="box" size="0.12 0.1 0.25" pos="0 0 0.2" mass="0" rgba="0.75 0.45 0.2 1"/>
          <site name="imu" pos="0 0 0.58"/>
          <body name="hip_left" pos="0 -0.18 0">
            <inertial pos="0 0 0" mass="17.98" diaginertia="0.2 0.2 0.2"/>
            <geom name="hip_left" type="cylinder" size="0.11 0.06" euler="1.5708 0 0" mass="0" rgba="0.3 0.3 0.35 1"/>
            <body name="rotor_a_left" childclass="rotor"><joint name="rotor_a_left"/><geom/></body>
            <body name="rotor_b_left" childclass="rotor"><joint name="rotor_b_left"/><geom/></body>
            <body name="thigh_left" childclass="link">
              <joint name="thigh_left" range="-1.6 1.6"/>
              <inertial pos="0 0 -0.22" mass="1.15" diaginertia="0.025 0.025 0.001"/>
              <geom name="thigh_left" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="0"/>
              <body name="shin_left" pos="0 0 -0.5">
                <joint name="knee_left" range="0.4 2.4"/>
                <inertial pos="0 0 -0.27" mass="1.19" diaginertia="0.03 0.03 0.001"/>
                <geom name="shin_left" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.018" mass="0"/>
                <geom name="foot_left" type="sphere" size="0.02" pos="0 0 -0.5" mass="0" rgba="0.1 0.1 0.1 1"/>
                <site name="foot_left" pos="0 0 -0.5" size="0.03"/>
              </body>
            </body>
          </body>
          <body name="hip_right" pos="0 0.18 0">
            <inertial pos="0 0 0" mass="17.98" diaginertia="0.2 0.2 0.2"/>
            <geom name="hip_right" type="cylinder" size="0.11 0.06" euler="1.5708 0 0" mass="0" rgba="0.3 0.3 0.35 1"/>
            <body name="rotor_a_right" childclass="rotor"><joint name="rotor_a_right"/><geom/></body>
            <body name="rotor_b_right" childclass="rotor"><joint name="rotor_b_right"/><geom/></body>
            <body name="thigh_right" childclass="link">
              <joint name="thigh_right" range="-1.6 1.6"/>
              <inertial pos="0 0 -0.22" mass="1.15" diaginertia="0.025 0.025 0.001"/>
              <geom name="thigh_right" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.02" mass="0" rgba="0.45 0.5 0.6 1"/>
              <body name="shin_right" pos="0 0 -0.5">
                <joint name="knee_right" range="0.4 2.4"/>
                <inertial pos="0 0 -0.27" mass="1.19" diaginertia="0.03 0.03 0.001"/>
                <geom name="shin_right" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.018" mass="0" rgba="0.45 0.5 0.6 1"/>
                <geom name="foot_right" type="sphere" size="0.02" pos="0 0 -0.5" mass="0" rgba="0.1 0.1 0.1 1"/>
                <site name="foot_right" pos="0 0 -0.5" size="0.03"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- compliant ground, friction 0.9; solref in direct (-stiffness, -damping) form -->
    <pair name="ground_left" geom1="foot_left" geom2="floor" condim="3" friction="0.9 0.9 0.005 0.0001 0.0001"
          solref="-2000 -100" solreffriction="-1000 -70" solimp="0.9 0.95 0.001 0.5 2"/>
    <pair name="ground_right" geom1="foot_right" geom2="floor" condim="3" friction="0.9 0.9 0.005 0.0001 0.0001"
          solref="-2000 -100" solreffriction="-1000 -70" solimp="0.9 0.95 0.001 0.5 2"/>
  </contact>

  <tendon>
    <!-- series-elastic springs: rotor angle minus the absolute angle of the segment it drives -->
    <fixed name="spring_a_left" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_a_left" coef="1"/><joint joint="thigh_left" coef="-1"/>
    </fixed>
    <fixed name="spring_b_left" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_b_left" coef="1"/><joint joint="thigh_left" coef="-1"/><joint joint="knee_left" coef="-1"/>
    </fixed>
    <fixed name="spring_a_right" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_a_right" coef="1"/><joint joint="thigh_right" coef="-1"/>
    </fixed>
    <fixed name="spring_b_right" stiffness="3500" damping="0.78" springlength="0">
      <joint joint="rotor_b_right" coef="1"/><joint joint="thigh_right" coef="-1"/><joint joint="knee_right" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <motor name="motor_a_left" class="motor" joint="rotor_a_left"/>
    <motor name="motor_b_left" class="motor" joint="rotor_b_left"/>
    <motor name="motor_a_right" class="motor" joint="rotor_a_right"/>
    <motor name="motor_b_right" class="motor" joint="rotor_b_right"/>
  </actuator>

  <sensor>
    <subtreecom name="com" body="torso"/>
    <subtreelinvel name="com_vel" body="torso"/>
    <framepos name="foot_left" objtype="site" objname="foot_left"/>
    <framepos name="foot_right" objtype="site" objname="foot_right"/>
    <!-- normal ground force on each foot (N): the flight stop reads it -->
    <touch name="grf_left" site="foot_left"/>
    <touch name="grf_right" site="foot_right"/>
  </sensor>
</mujoco>
