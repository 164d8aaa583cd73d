<!-- Crazyflie 2.1 airframe for viper-sim (figures and sources: README.md beside this file).
     This file is drone 0 of a scene: every name below ends in the drone index "0";
     viper_sim.sim.scene copies the body, actuators and sensors once per drone and
     replaces that trailing index. It also opens on its own:
       python -m mujoco.viewer with mjcf set to this file
     Frame: body x forward, y left, z up (FLU); world ENU. -->
<mujoco model="crazyflie2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.6 0.6 0.6 1"/>
    <body name="drone0" pos="0 0 0.03">
      <freejoint name="drone_joint0"/>
      <!-- mass and inertia (DESIGN.md): 27 g, diag(1.66e-5, 1.67e-5, 2.93e-5) kg m^2 -->
      <inertial pos="0 0 0" mass="0.027" diaginertia="1.66e-5 1.67e-5 2.93e-5"/>
      <!-- collision: one box covering the four rotor discs (0.0325 + 0.0225 m) -->
      <geom name="hull0" type="box" size="0.056 0.056 0.012" mass="0" group="3" rgba="1 0 0 0.2"/>
      <!-- visual only -->
      <geom name="body_vis0" type="box" size="0.015 0.015 0.006" mass="0" contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
      <geom name="arm_a0" type="capsule" fromto="-0.0325 -0.0325 0  0.0325 0.0325 0" size="0.003" mass="0" contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="arm_b0" type="capsule" fromto="-0.0325 0.0325 0  0.0325 -0.0325 0" size="0.003" mass="0" contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="prop1_0" type="cylinder" pos="0.0325 -0.0325 0.008" size="0.0225 0.0008" mass="0" contype="0" conaffinity="0" group="1" rgba="0.9 0.2 0.2 0.6"/>
      <geom name="prop2_0" type="cylinder" pos="-0.0325 -0.0325 0.008" size="0.0225 0.0008" mass="0" contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.3 0.6"/>
      <geom name="prop3_0" type="cylinder" pos="-0.0325 0.0325 0.008" size="0.0225 0.0008" mass="0" contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.3 0.6"/>
      <geom name="prop4_0" type="cylinder" pos="0.0325 0.0325 0.008" size="0.0225 0.0008" mass="0" contype="0" conaffinity="0" group="1" rgba="0.9 0.2 0.2 0.6"/>
      <!-- rotor sites: M1 front-right, M2 back-right, M3 back-left, M4 front-left (firmware numbering) -->
      <site name="rotor1_0" pos="0.0325 -0.0325 0.008" size="0.004"/>
      <site name="rotor2_0" pos="-0.0325 -0.0325 0.008" size="0.004"/>
      <site name="rotor3_0" pos="-0.0325 0.0325 0.008" size="0.004"/>
      <site name="rotor4_0" pos="0.0325 0.0325 0.008" size="0.004"/>
      <site name="imu0" pos="0 0 0" size="0.003"/>
      <!-- downward rangefinder: MuJoCo measures along the site's +z axis, so +z points down -->
      <site name="range_site0" pos="0 0 -0.013" zaxis="0 0 -1" size="0.002"/>
      <!-- downward camera: a MuJoCo camera looks along its -z axis (down here), image up = body +y -->
      <camera name="down_cam0" pos="0 0 -0.013" fovy="42"/>
    </body>
  </worldbody>

  <actuator>
    <!-- thrust in N along rotor +z; yaw reaction torque 0.00699 N m per N, sign by spin
         (diagonal pairs share a spin; M1, M3: +z reaction). Motor lag: first-order filter. -->
    <general name="motor1_0" site="rotor1_0" gear="0 0 1 0 0 0.00699" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 0.15"/>
    <general name="motor2_0" site="rotor2_0" gear="0 0 1 0 0 -0.00699" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 0.15"/>
    <general name="motor3_0" site="rotor3_0" gear="0 0 1 0 0 0.00699" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 0.15"/>
    <general name="motor4_0" site="rotor4_0" gear="0 0 1 0 0 -0.00699" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 0.15"/>
  </actuator>

  <sensor>
    <gyro name="gyro0" site="imu0"/>
    <accelerometer name="accel0" site="imu0"/>
    <rangefinder name="range0" site="range_site0" cutoff="4.0"/>
  </sensor>
</mujoco>
