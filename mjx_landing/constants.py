"""Physical constants and the names in the MJCF (no logic, no JAX, no files).

Numbers come from the vehicles' published specifications (Crazyflie 2.x as in
gym-pybullet-drones' ``cf2x``, Clearpath Husky A200) and the paper's task definitions.
The MJCF files themselves are package data (``mjx_landing.sim.scene``).
"""

import math

# --- Names in the MJCF (ids are always looked up by these) -------------------------------
DRONE_BODY = "drone"
DRONE_JOINT = "drone_root"
ROTOR_ACTUATORS = ("rotor0", "rotor1", "rotor2", "rotor3")
UGV_BODY = "husky"
UGV_JOINT = "husky_root"
WHEEL_JOINTS = ("wheel_fl", "wheel_rl", "wheel_fr", "wheel_rr")  # left, left, right, right
WHEEL_ACTUATORS = ("drive_fl", "drive_rl", "drive_fr", "drive_rr")
WHEEL_CONTACT_PAIRS = ("floor_wheel_fl", "floor_wheel_rl", "floor_wheel_fr", "floor_wheel_rr")  # tyre-floor
LEFT_WHEELS = (0, 1)  # positions in WHEEL_ACTUATORS
RIGHT_WHEELS = (2, 3)
FLOOR_GEOM = "floor"
CHASSIS_GEOM = "chassis"
OUTER_AREA_GEOM = "outer_area"
INNER_AREA_GEOM = "inner_area"
LANDING_SITE = "landing_target"
# Contact sensors ("found" counts) whose sum tells what the drone touches.
TOUCH_SENSORS = {
    "inner": ("touch_inner",),
    "outer": ("touch_outer",),
    "chassis": ("touch_chassis",),
    "floor": ("touch_floor0", "touch_floor1", "touch_floor2", "touch_floor3"),
}
TRACKING_CAMERA = "follow"

# --- Environment -------------------------------------------------------------------------
GRAVITY = 9.8  # m/s^2, as in gym-pybullet-drones; the scene's too (sim.scene.load_model)

# --- Crazyflie 2.x ("cf2x") ----------------------------------------------------------------
CF_MASS = 0.027  # kg
CF_ROTOR_XY = 0.028  # m, rotors at (+-0.028, +-0.028) in an X layout
CF_INERTIA = (1.4e-5, 1.4e-5, 2.17e-5)  # kg m^2
CF_KF = 3.16e-10  # N / RPM^2
CF_KM = 7.94e-12  # N m / RPM^2
CF_THRUST2WEIGHT = 2.25
CF_HOVER_RPM = math.sqrt(GRAVITY * CF_MASS / (4.0 * CF_KF))  # ~14 468, the rotors' start speed
CF_MAX_RPM = math.sqrt(CF_THRUST2WEIGHT * GRAVITY * CF_MASS / (4.0 * CF_KF))  # ~21 703
CF_MAX_ROTOR_THRUST = CF_KF * CF_MAX_RPM**2  # N, ~0.149
# Rotor order and yaw sign (+1 spins so that its drag torque is +z): rotor i sits at
# ROTOR_POSITIONS[i]; the gym-pybullet-drones cf2x convention.
ROTOR_POSITIONS = (
    (CF_ROTOR_XY, -CF_ROTOR_XY),
    (-CF_ROTOR_XY, -CF_ROTOR_XY),
    (-CF_ROTOR_XY, CF_ROTOR_XY),
    (CF_ROTOR_XY, CF_ROTOR_XY),
)
ROTOR_YAW_SIGNS = (-1.0, 1.0, -1.0, 1.0)
# The air near the deck (mjx_landing.sim.aero): gym-pybullet-drones' cf2x.urdf coefficients.
CF_PROP_RADIUS = 2.31348e-2  # m
CF_GROUND_EFFECT_COEFF = 11.36859  # gnd_eff_coeff
CF_DRAG_COEFF_XY = 9.1785e-7  # drag_coeff_xy, N s / (m rad)
CF_DRAG_COEFF_Z = 10.311e-7  # drag_coeff_z
# Motor time constant: RotorPy's Crazyflie parameters (rotorpy/vehicles/crazyflie_params.py,
# "tau_m", 5 ms), the one published Crazyflie 2.x figure this project found.
CF_MOTOR_TAU = 0.005  # s

# --- Clearpath Husky A200 ------------------------------------------------------------------
HUSKY_MASS = 50.0  # kg, chassis + four wheels
HUSKY_WHEEL_MASS = 2.64  # kg each (URDF)
HUSKY_WHEEL_RADIUS = 0.1651  # m
HUSKY_WHEEL_WIDTH = 0.1143  # m
HUSKY_WHEELBASE = 0.512  # m
HUSKY_TRACK = 0.555  # m (effective)
HUSKY_MAX_SPEED = 1.0  # m/s

# --- Observation and action (eq. 2 of the paper; the env's docstring tells their units) ---------
OBSERVATION_NAMES = (
    "rel_pos_x", "rel_pos_y", "rel_pos_z", "rel_vel_x", "rel_vel_y", "rel_vel_z",
    "cmd_speed", "cmd_turn_rate",
)
REL_POS = slice(0, 3)  # observation entries rel_pos_{x,y,z}
REL_VEL = slice(3, 6)  # observation entries rel_vel_{x,y,z}
RELATIVE = slice(0, 6)  # rel_pos and rel_vel: the state part of the observation
ACTION_NAMES = ("offset_x", "offset_y", "offset_z")

# --- Tasks (paper Sec. V) --------------------------------------------------------------------
TASK_SPEEDS = (0.1, 0.2, 0.3)  # m/s
TASK_TURN_RATES = (-math.pi / 4, 0.0, math.pi / 4)  # rad/s
TRAINING_TASKS = tuple((v, w) for v in TASK_SPEEDS for w in TASK_TURN_RATES)
UNSEEN_TASK = (0.25, 0.5)
# The paper's start: radius m, elevation rad, azimuth rad from +x (pi/2: the UGV's left)
PAPER_START_POSE = (3.0, math.pi / 8, math.pi / 2)
TASK_BOX = ((0.0, 0.4), (-1.0, 1.0))  # (v m/s, w rad/s): the robust preset's box of tasks and its suite's
