<!-- PX4-class X quadrotor (x500 geometry, 1.3 kg) for viper-sim; figures and sources in README.md.
     Like every airframe here this file is drone 0 of a scene (all names end in 0). -->
<mujoco model="x500">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>

  <worldbody>
    <light name="sun" pos="0 0 5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.05" rgba="0.6 0.6 0.6 1"/>
    <body name="drone0" pos="0 0 0.07">
      <freejoint name="drone_joint0"/>
      <!-- 1.3 kg (DESIGN.md); inertia: PX4 x500 model (2.0 kg: 0.02167, 0.02167, 0.04) scaled by 1.3/2.0 -->
      <inertial pos="0 0 0" mass="1.3" diaginertia="0.01408 0.01408 0.026"/>
      <!-- collision: box covering the rotor discs (0.174 + 0.127 m) -->
      <geom name="hull0" type="box" size="0.301 0.301 0.06" mass="0" group="3" rgba="1 0 0 0.2"/>
      <geom name="body_vis0" type="box" size="0.07 0.07 0.03" mass="0" contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
      <geom name="arm_a0" type="capsule" fromto="-0.174 -0.174 0  0.174 0.174 0" size="0.012" mass="0" contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="arm_b0" type="capsule" fromto="-0.174 0.174 0  0.174 -0.174 0" size="0.012" mass="0" contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="prop1_0" type="cylinder" pos="0.174 -0.174 0.04" size="0.127 0.002" mass="0" contype="0" conaffinity="0" group="1" rgba="0.9 0.2 0.2 0.5"/>
      <geom name="prop2_0" type="cylinder" pos="-0.174 -0.174 0.04" size="0.127 0.002" mass="0" contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.3 0.5"/>
      <geom name="prop3_0" type="cylinder" pos="-0.174 0.174 0.04" size="0.127 0.002" mass="0" contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.3 0.5"/>
      <geom name="prop4_0" type="cylinder" pos="0.174 0.174 0.04" size="0.127 0.002" mass="0" contype="0" conaffinity="0" group="1" rgba="0.9 0.2 0.2 0.5"/>
      <!-- M1 front-right, M2 back-right, M3 back-left, M4 front-left -->
      <site name="rotor1_0" pos="0.174 -0.174 0.04" size="0.01"/>
      <site name="rotor2_0" pos="-0.174 -0.174 0.04" size="0.01"/>
      <site name="rotor3_0" pos="-0.174 0.174 0.04" size="0.01"/>
      <site name="rotor4_0" pos="0.174 0.174 0.04" size="0.01"/>
      <site name="imu0" pos="0 0 0" size="0.01"/>
      <site name="range_site0" pos="0 0 -0.061" zaxis="0 0 -1" size="0.005"/>
      <camera name="down_cam0" pos="0 0 -0.061" fovy="42"/>
    </body>
  </worldbody>

  <actuator>
    <!-- thrust in N, up to 13 N per rotor (DESIGN.md); yaw 0.016 N m per N (PX4 x500 momentConstant);
         FR and BL spin counter-clockwise seen from above (reaction -z), as rotor_0/rotor_1 in PX4's x500. -->
    <general name="motor1_0" site="rotor1_0" gear="0 0 1 0 0 -0.016" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 13"/>
    <general name="motor2_0" site="rotor2_0" gear="0 0 1 0 0 0.016" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 13"/>
    <general name="motor3_0" site="rotor3_0" gear="0 0 1 0 0 -0.016" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 13"/>
    <general name="motor4_0" site="rotor4_0" gear="0 0 1 0 0 0.016" dyntype="filter" dynprm="0.02" gainprm="1" ctrlrange="0 13"/>
  </actuator>

  <sensor>
    <gyro name="gyro0" site="imu0"/>
    <accelerometer name="accel0" site="imu0"/>
    <rangefinder name="range0" site="range_site0" cutoff="10.0"/>
  </sensor>
</mujoco>
