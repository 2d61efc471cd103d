<!-- Clearpath Husky A200-sized skid-steer UGV (constants in mjx_landing/constants.py). The chassis rides on
     a free joint; four wheels on hinge joints are driven by velocity servos and roll on the
     floor through real contacts, so skidding in turns is simulated, not scripted. The top
     plate carries a landing deck of two separate geoms: the outer area (0.6 x 0.6 m) and,
     4 mm proud of it, the inner area (0.3 x 0.3 m) whose touch counts as a landing. The body
     origin sits at axle height; the top plate is 0.39 m above the floor with rigid wheels,
     0.384 m at rest on the compliant tyre contacts of scene.xml. The chassis starts at that
     settled height, 6.0 mm below the wheel radius: started exactly at the radius, every wheel
     contact began at distance 0, on or off by float rounding, which gave the first physics
     step a random yaw kick (up to 0.008 rad/s) that differed between a vmapped batch and a
     single run.
     The deck is 3 cm thick (inner area 0.418 m above the floor at rest): contacts are found
     once per 0.02 s physics step, so a foot arriving at v sinks up to v * dt (2 cm at 1 m/s)
     before it is pushed back, and a 4 mm plate let touchdowns faster than about 0.4 m/s
     through to the chassis. 3 cm stops them on the inner area up to 1.4 m/s.
     Wheel armature 0.5 kg m^2 stands for the motor and gearbox inertia reflected to the
     wheel (a motor rotor of ~1e-4 kg m^2 behind a ~70:1 gearbox). With 0.02 (wheel alone:
     0.056 kg m^2), a wheel unloaded by the contacts under its servo saturated at +-80 N m
     gained 14 rad/s per 0.01 s step, overshot, and bang-banged between -2 and -16 rad/s
     (command -10) in skid turns. -->
<mujoco model="husky">
  <default>
    <default class="wheel">
      <joint type="hinge" axis="0 1 0" damping="0.1" armature="0.5"/>
      <geom type="cylinder" size="0.1651 0.05715" zaxis="0 1 0" mass="2.64" contype="0"
            conaffinity="0" condim="3" rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="drive">
      <velocity kv="40" forcelimited="true" forcerange="-80 80"/>
    </default>
    <default class="ugv_visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" density="0"/>
    </default>
  </default>

  <worldbody>
    <body name="husky" pos="0 0 0.15910">
      <freejoint name="husky_root"/>
      <camera name="follow" mode="trackcom" pos="-2.5 -3.5 2.6" xyaxes="0.81 -0.58 0 0.3 0.42 0.86"/>
      <geom name="chassis" type="box" size="0.495 0.335 0.1125" pos="0 0 0.1125" mass="39.44"
            contype="0" conaffinity="0" rgba="0.95 0.75 0.1 1"/>
      <geom name="outer_area" type="box" size="0.3 0.3 0.015" pos="0 0 0.240" mass="0"
            contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.95 0.95 0.95 1"/>
      <geom name="inner_area" type="box" size="0.15 0.15 0.017" pos="0 0 0.242" mass="0"
            contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" rgba="0.1 0.3 0.9 1"/>
      <site name="landing_target" pos="0 0 0.259" size="0.01" rgba="1 0 0 1"/>
      <body name="wheel_fl_link" pos="0.256 0.2775 0">
        <joint name="wheel_fl" class="wheel"/>
        <geom name="wheel_fl_geom" class="wheel"/>
      </body>
      <body name="wheel_rl_link" pos="-0.256 0.2775 0">
        <joint name="wheel_rl" class="wheel"/>
        <geom name="wheel_rl_geom" class="wheel"/>
      </body>
      <body name="wheel_fr_link" pos="0.256 -0.2775 0">
        <joint name="wheel_fr" class="wheel"/>
        <geom name="wheel_fr_geom" class="wheel"/>
      </body>
      <body name="wheel_rr_link" pos="-0.256 -0.2775 0">
        <joint name="wheel_rr" class="wheel"/>
        <geom name="wheel_rr_geom" class="wheel"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="drive_fl" class="drive" joint="wheel_fl"/>
    <velocity name="drive_rl" class="drive" joint="wheel_rl"/>
    <velocity name="drive_fr" class="drive" joint="wheel_fr"/>
    <velocity name="drive_rr" class="drive" joint="wheel_rr"/>
  </actuator>
</mujoco>
