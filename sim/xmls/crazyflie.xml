<!--
  Crazyflie 2.x as one rigid body with four rotor sites, in a 4 m x 4 m x 3 m room.
  Numbers are defaults; sim/mujoco_model.py overwrites mass, inertia, rotor geometry, motor time
  constant, yaw-torque gear and timestep from SimConfig when it loads this file, so one config drives
  every backend.
  Sources: mass 27 g (Bitcraze; MuJoCo Menagerie); full inertia (Foerster 2015, ETH thesis, 1e-6 kg m^2);
  rotors at (+-0.0325, +-0.0325) m = firmware armLength 0.046 m on the diagonals; yaw torque
  0.005964552 N m per N (firmware thrustToTorque); motor lag 25 ms (Lambert et al. 2019).
  Motor numbering and spin as crazyflie-firmware power_distribution_quadrotor.c: M1 front-right (CCW,
  drag torque -z), M2 back-right (CW, +z), M3 back-left (CCW), M4 front-left (CW); body x forward, y left.
  Contacts: only the four legs against the floor (walls and ceiling end a flight by a position check).
-->
<mujoco model="crazyflie2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81" density="0" viscosity="0">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.35 0.37 0.4"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="wall" rgba="0.85 0.85 0.9 0.15"/>
    <material name="pcb" rgba="0.1 0.1 0.12 1"/>
    <material name="prop_cw" rgba="0.2 0.5 0.9 0.6"/>
    <material name="prop_ccw" rgba="0.9 0.4 0.2 0.6"/>
  </asset>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="leg">
      <geom type="sphere" size="0.003" contype="1" conaffinity="0" group="3" density="0"
            friction="0.8 0.005 0.0001" solref="0.01 1"/>
    </default>
    <default class="rotor">
      <!-- thrust N along the rotor's z; yaw torque by gear[5] = +-thrustToTorque; state = thrust -->
      <general dyntype="filterexact" dynprm="0.025" gaintype="fixed" gainprm="1"
               biastype="none" ctrlrange="0 0.3" actrange="0 0.3"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 2.9" dir="0 0 -1" directional="false"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="grid" contype="0" conaffinity="1"/>
    <geom name="wall_px" class="visual" type="box" pos="2 0 1.5" size="0.005 2 1.5" material="wall"/>
    <geom name="wall_nx" class="visual" type="box" pos="-2 0 1.5" size="0.005 2 1.5" material="wall"/>
    <geom name="wall_py" class="visual" type="box" pos="0 2 1.5" size="2 0.005 1.5" material="wall"/>
    <geom name="wall_ny" class="visual" type="box" pos="0 -2 1.5" size="2 0.005 1.5" material="wall"/>
    <camera name="chase" mode="trackcom" pos="-0.3 -0.3 0.2" xyaxes="1 -1 0 0.3 0.3 1"/>
    <camera name="room" pos="0 -3.5 2.0" xyaxes="1 0 0 0 0.5 0.87"/>

    <body name="cf2" pos="0 0 0.018">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="0.027"
                fullinertia="16.571710e-6 16.655602e-6 29.261652e-6 0.830806e-6 0.718277e-6 1.800197e-6"/>
      <geom name="pcb" class="visual" type="box" size="0.015 0.015 0.004" material="pcb"/>
      <geom name="arm_a" class="visual" type="capsule" fromto="-0.0325 -0.0325 0 0.0325 0.0325 0"
            size="0.0025" material="pcb"/>
      <geom name="arm_b" class="visual" type="capsule" fromto="-0.0325 0.0325 0 0.0325 -0.0325 0"
            size="0.0025" material="pcb"/>
      <geom name="prop1" class="visual" type="cylinder" pos="0.0325 -0.0325 0.006" size="0.023 0.001" material="prop_ccw"/>
      <geom name="prop2" class="visual" type="cylinder" pos="-0.0325 -0.0325 0.006" size="0.023 0.001" material="prop_cw"/>
      <geom name="prop3" class="visual" type="cylinder" pos="-0.0325 0.0325 0.006" size="0.023 0.001" material="prop_ccw"/>
      <geom name="prop4" class="visual" type="cylinder" pos="0.0325 0.0325 0.006" size="0.023 0.001" material="prop_cw"/>
      <geom name="leg1" class="leg" pos="0.0325 -0.0325 -0.015"/>
      <geom name="leg2" class="leg" pos="-0.0325 -0.0325 -0.015"/>
      <geom name="leg3" class="leg" pos="-0.0325 0.0325 -0.015"/>
      <geom name="leg4" class="leg" pos="0.0325 0.0325 -0.015"/>
      <site name="m1" pos="0.0325 -0.0325 0"/>
      <site name="m2" pos="-0.0325 -0.0325 0"/>
      <site name="m3" pos="-0.0325 0.0325 0"/>
      <site name="m4" pos="0.0325 0.0325 0"/>
      <site name="imu" pos="0 0 0"/>
    </body>
  </worldbody>

  <actuator>
    <general name="m1" class="rotor" site="m1" gear="0 0 1 0 0 -0.005964552"/>
    <general name="m2" class="rotor" site="m2" gear="0 0 1 0 0 0.005964552"/>
    <general name="m3" class="rotor" site="m3" gear="0 0 1 0 0 -0.005964552"/>
    <general name="m4" class="rotor" site="m4" gear="0 0 1 0 0 0.005964552"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.018 1 0 0 0"/>
  </keyframe>
</mujoco>
