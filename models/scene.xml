<!-- The landing scene: floor, the Husky at the origin heading +x, the Crazyflie at the
     paper's nominal start pose. Gravity is not set here: mjx_landing.models.load_model sets
     it from constants.GRAVITY, the number the cascade PID uses. Only the contact pairs that matter exist (every geom has
     contype = conaffinity = 0; the pairs below are explicit): wheels on the floor, and the
     drone's four feet against the floor, the chassis and both landing areas. Contact
     sensors (data="found") tell the environment what the drone touches.
     The wheel-floor contacts are compliant, like tyres (solref 0.1 s, solimp 0.3-0.95 over
     1 cm; 6 mm sag at rest). With MuJoCo's default stiff contacts the rigid four-wheeled
     chassis rocked on diagonal wheel pairs in skid turns (the lateral skid friction twists
     it), lifting wheels alternately at the control rate: the plate bounced 15-90 mm, the
     chassis moved up and down at up to 1 m/s, a resting drone was thrown off, and about one
     10 s turning run in 50 flipped the UGV. Now turns are smooth (chassis |vz| ~1 mm/s). -->
<mujoco model="landing_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" iterations="4" ls_iterations="8" integrator="implicitfast"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.36 0.32" rgb2="0.28 0.31 0.28"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="20 20" reflectance="0.05"/>
  </asset>

  <include file="husky.xml"/>
  <include file="quadrotor.xml"/>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="0"/>
  </worldbody>

  <contact>
    <pair name="floor_wheel_fl" geom1="floor" geom2="wheel_fl_geom" condim="3" solref="0.1 1" solimp="0.3 0.95 0.01" friction="0.8 0.8 0.005 0.0001 0.0001"/>
    <pair name="floor_wheel_rl" geom1="floor" geom2="wheel_rl_geom" condim="3" solref="0.1 1" solimp="0.3 0.95 0.01" friction="0.8 0.8 0.005 0.0001 0.0001"/>
    <pair name="floor_wheel_fr" geom1="floor" geom2="wheel_fr_geom" condim="3" solref="0.1 1" solimp="0.3 0.95 0.01" friction="0.8 0.8 0.005 0.0001 0.0001"/>
    <pair name="floor_wheel_rr" geom1="floor" geom2="wheel_rr_geom" condim="3" solref="0.1 1" solimp="0.3 0.95 0.01" friction="0.8 0.8 0.005 0.0001 0.0001"/>
    <pair geom1="floor" geom2="drone_foot0"/>
    <pair geom1="floor" geom2="drone_foot1"/>
    <pair geom1="floor" geom2="drone_foot2"/>
    <pair geom1="floor" geom2="drone_foot3"/>
    <pair geom1="chassis" geom2="drone_foot0"/>
    <pair geom1="chassis" geom2="drone_foot1"/>
    <pair geom1="chassis" geom2="drone_foot2"/>
    <pair geom1="chassis" geom2="drone_foot3"/>
    <pair geom1="outer_area" geom2="drone_foot0"/>
    <pair geom1="outer_area" geom2="drone_foot1"/>
    <pair geom1="outer_area" geom2="drone_foot2"/>
    <pair geom1="outer_area" geom2="drone_foot3"/>
    <pair geom1="inner_area" geom2="drone_foot0"/>
    <pair geom1="inner_area" geom2="drone_foot1"/>
    <pair geom1="inner_area" geom2="drone_foot2"/>
    <pair geom1="inner_area" geom2="drone_foot3"/>
  </contact>

  <sensor>
    <!-- MJX matches contact sensors by geom only. The landing areas and the chassis pair
         with nothing but the drone's feet; the floor also carries the wheels, so the
         drone's floor contacts are sensed foot by foot. -->
    <contact name="touch_inner" geom1="inner_area" data="found"/>
    <contact name="touch_outer" geom1="outer_area" data="found"/>
    <contact name="touch_chassis" geom1="chassis" data="found"/>
    <contact name="touch_floor0" geom1="floor" geom2="drone_foot0" data="found"/>
    <contact name="touch_floor1" geom1="floor" geom2="drone_foot1" data="found"/>
    <contact name="touch_floor2" geom1="floor" geom2="drone_foot2" data="found"/>
    <contact name="touch_floor3" geom1="floor" geom2="drone_foot3" data="found"/>
  </sensor>
</mujoco>
