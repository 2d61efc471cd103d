<!-- Crazyflie 2.x nano-quadrotor (constants of gym-pybullet-drones' cf2x, in mjx_landing/constants.py).
     Four rotors in an X layout; each actuator's control is that rotor's thrust in newtons,
     applied along the body z axis at the rotor site, with the drag torque km/kf * thrust
     about z (alternating sign). Collision: four small spheres under the rotors (MJX cannot
     collide the URDF's cylinder with a box). -->
<mujoco model="quadrotor">
  <default>
    <default class="cf_visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" density="0"/>
    </default>
    <default class="cf_collision">
      <geom type="sphere" size="0.01" contype="0" conaffinity="0" group="3" mass="0"
            density="0" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.3 0.3 1"/>
    </default>
    <default class="rotor">
      <general ctrllimited="true" ctrlrange="0 0.1488"/>
    </default>
  </default>

  <worldbody>
    <body name="drone" pos="0 2.77 1.54">
      <freejoint name="drone_root"/>
      <inertial pos="0 0 0" mass="0.027" diaginertia="1.4e-5 1.4e-5 2.17e-5"/>
      <geom name="drone_hull" class="cf_visual" type="box" size="0.016 0.016 0.006" rgba="0.15 0.15 0.15 1"/>
      <geom class="cf_visual" type="capsule" size="0.003" fromto="0 0 0 0.028 -0.028 0" rgba="0.2 0.2 0.2 1"/>
      <geom class="cf_visual" type="capsule" size="0.003" fromto="0 0 0 -0.028 -0.028 0" rgba="0.2 0.2 0.2 1"/>
      <geom class="cf_visual" type="capsule" size="0.003" fromto="0 0 0 -0.028 0.028 0" rgba="0.2 0.2 0.2 1"/>
      <geom class="cf_visual" type="capsule" size="0.003" fromto="0 0 0 0.028 0.028 0" rgba="0.2 0.2 0.2 1"/>
      <geom class="cf_visual" type="cylinder" size="0.022 0.001" pos="0.028 -0.028 0.008" rgba="0.9 0.1 0.1 0.6"/>
      <geom class="cf_visual" type="cylinder" size="0.022 0.001" pos="-0.028 -0.028 0.008" rgba="0.1 0.1 0.9 0.6"/>
      <geom class="cf_visual" type="cylinder" size="0.022 0.001" pos="-0.028 0.028 0.008" rgba="0.1 0.1 0.9 0.6"/>
      <geom class="cf_visual" type="cylinder" size="0.022 0.001" pos="0.028 0.028 0.008" rgba="0.9 0.1 0.1 0.6"/>
      <geom name="drone_foot0" class="cf_collision" pos="0.028 -0.028 -0.008"/>
      <geom name="drone_foot1" class="cf_collision" pos="-0.028 -0.028 -0.008"/>
      <geom name="drone_foot2" class="cf_collision" pos="-0.028 0.028 -0.008"/>
      <geom name="drone_foot3" class="cf_collision" pos="0.028 0.028 -0.008"/>
      <site name="rotor0" pos="0.028 -0.028 0"/>
      <site name="rotor1" pos="-0.028 -0.028 0"/>
      <site name="rotor2" pos="-0.028 0.028 0"/>
      <site name="rotor3" pos="0.028 0.028 0"/>
      <site name="drone_imu" pos="0 0 0"/>
    </body>
  </worldbody>

  <actuator>
    <!-- gear = (force along z, torque about z) per newton of thrust; km / kf = 0.025127 m -->
    <general name="rotor0" class="rotor" site="rotor0" gear="0 0 1 0 0 -0.025127"/>
    <general name="rotor1" class="rotor" site="rotor1" gear="0 0 1 0 0 0.025127"/>
    <general name="rotor2" class="rotor" site="rotor2" gear="0 0 1 0 0 -0.025127"/>
    <general name="rotor3" class="rotor" site="rotor3" gear="0 0 1 0 0 0.025127"/>
  </actuator>
</mujoco>
