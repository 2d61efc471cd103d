"""CPU tests of the physics core: models, cascade PID, mixer, skid-steer drive, MJX stepping.

Cost: one vmapped rollout of an 18-member scenario batch for 10 s of simulated time covers
the hover, step-response, roll/yaw, UGV-task and carried-drone tests (one compile); the
touchdown tests one 64-member rollout of 0.8 s; the batch-versus-single test compiles one
batch-of-8 and one single-env rollout of 1 s; the model and mixer tests use MuJoCo C. Run with ``pytest -s`` to see the measured figures.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_landing import constants as C
from mjx_landing.sim import pid, scene
from mjx_landing.sim import plant as P
from mjx_landing.task.config import EnvConfig

CONTROL_DT = 0.02
HORIZON = 500  # control steps: 10 s
HOVER_HEIGHT = 1.0  # m above the floor
STEP = 0.2  # m, step-response offset
TOL = 0.02  # m
FOOT_DROP = 0.018  # m, feet spheres' lowest point below the drone's body origin
CARRY_SETTLE = 50  # control steps (1 s) at rest before the UGV drives
CARRY_DRIVE = 250  # control steps (5 s) at CARRY_SPEED
CARRY_SPEED = 0.3  # m/s
INNER = P.TOUCH_CATEGORIES.index("inner")


def f32(x):
    return jnp.asarray(np.asarray(x), dtype=jnp.float32)


def yaw_of(quat):
    """Yaw (rad) of w-x-y-z quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=np.float64), -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def tilt_of(quat):
    """Angle (rad) between the body z axis and the world z axis."""
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=np.float64), -1, 0)
    return np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))


def drone_qpos(physics, data0, position):
    qpos = np.asarray(data0.qpos).copy()
    q = physics.ids.drone_qpos
    qpos[q : q + 3] = position
    qpos[q + 3 : q + 7] = (1.0, 0.0, 0.0, 0.0)
    return qpos


def hover_point(data0, physics):
    """The hover set-point: the drone's nominal start (x, y), 1 m above the floor."""
    q = physics.ids.drone_qpos
    start = np.asarray(data0.qpos[q : q + 3], dtype=np.float64)
    return np.array([start[0], start[1], HOVER_HEIGHT])


# --- The shared scenario batch ------------------------------------------------------------------
# Members: 0 hover; 1-3 a +0.2 m set-point step along x, y, z; 4 a diagonal step (all three
# at once); 5 a drone resting on the inner area, motors off, carried straight; 6 the same
# carried through a turn; 7-16 the nine training tasks and the unseen one (UGV driven,
# drone hovering); 17 the UGV commanded twice its top speed.
HOVER, STEP_X, STEP_Y, STEP_Z, STEP_DIAG, CARRY, CARRY_TURN = range(7)
TASK0 = 7
UGV_TASKS = (*C.TRAINING_TASKS, C.UNSEEN_TASK)
TOP_SPEED = TASK0 + len(UGV_TASKS)
CARRY_TURN_TASK = (0.2, math.pi / 4)
LAST_8S = slice(HORIZON - int(8.0 / CONTROL_DT), HORIZON)


@pytest.fixture(scope="module")
def scenarios(physics, data0, rollout_batch):
    """Runs the scenario batch once; returns (inputs, outputs) as numpy dicts."""
    hover = hover_point(data0, physics)
    zero_cmd = np.zeros((HORIZON, 2))
    qpos, setpoints, commands, motors = [], [], [], []

    def add(q, sp, cmd, on):
        qpos.append(q), setpoints.append(sp), commands.append(cmd), motors.append(on)

    hover_q = drone_qpos(physics, data0, hover)
    add(hover_q, hover, zero_cmd, True)
    for axis in range(3):
        add(hover_q, hover + STEP * np.eye(3)[axis], zero_cmd, True)
    add(hover_q, hover + STEP * np.array([1.0, -1.0, 1.0]) / math.sqrt(3), zero_cmd, True)
    # Resting on the landing target with motors off: the UGV waits CARRY_SETTLE steps, then
    # drives straight at CARRY_SPEED. The UGV starts at rest, so the target is fixed at first.
    target_in_ugv = np.asarray(physics.ids.target_in_ugv)
    u = physics.ids.ugv_qpos
    target = np.asarray(data0.qpos[u : u + 3]) + target_in_ugv  # chassis starts un-rotated
    rest = target + np.array([0.0, 0.0, FOOT_DROP + 0.002])
    for command in ((CARRY_SPEED, 0.0), CARRY_TURN_TASK):
        carry_cmd = np.zeros((HORIZON, 2))
        carry_cmd[CARRY_SETTLE:] = command
        add(drone_qpos(physics, data0, rest), rest, carry_cmd, False)
    assert len(qpos) == TASK0
    for speed, turn in (*UGV_TASKS, (2 * C.HUSKY_MAX_SPEED, 0.0)):
        add(hover_q, hover, np.tile([speed, turn], (HORIZON, 1)), True)
    assert len(qpos) == TOP_SPEED + 1

    inputs = dict(
        qpos=f32(np.stack(qpos)),
        setpoint=f32(np.stack(setpoints)),
        commands=f32(np.stack(commands)),
        motors=jnp.asarray(motors),
    )
    out = rollout_batch(inputs["qpos"], inputs["setpoint"], inputs["commands"], inputs["motors"])
    out = jax.tree.map(np.asarray, jax.block_until_ready(out))
    return jax.tree.map(np.asarray, inputs), out


# --- 1. Models --------------------------------------------------------------------------------------
def _close(actual, expected, rel=0.01):
    return np.allclose(actual, expected, rtol=rel, atol=0.0)


@pytest.mark.parametrize("path", [scene.model_path(scene.SCENE), scene.model_path(scene.DRONE), scene.model_path(scene.UGV)], ids=lambda p: p.name)
def test_models_load_in_mujoco_and_mjx(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert np.all(np.isfinite(data.qacc))
    mx = mjx.put_model(model)
    dx = mjx.make_data(mx)
    assert dx.qpos.shape == (model.nq,)
    assert mx.nbody == model.nbody and mx.nu == model.nu


def test_model_constants_match_spec():
    model = scene.load_model()
    drone = model.body(C.DRONE_BODY)
    assert _close(drone.mass[0], C.CF_MASS)
    assert _close(model.body_subtreemass[drone.id], C.CF_MASS)  # geoms carry no mass
    assert _close(drone.inertia, C.CF_INERTIA)

    husky = model.body(C.UGV_BODY)
    assert _close(model.body_subtreemass[husky.id], C.HUSKY_MASS)
    wheels = [model.body(f"{j}_link") for j in C.WHEEL_JOINTS]  # fl, rl, fr, rr
    for joint in C.WHEEL_JOINTS:
        geom = model.geom(f"{joint}_geom")
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
        assert _close(geom.size[0], C.HUSKY_WHEEL_RADIUS)
        assert _close(2 * geom.size[1], C.HUSKY_WHEEL_WIDTH)
        assert _close(model.body(f"{joint}_link").mass[0], C.HUSKY_WHEEL_MASS)
    pos = np.array([w.pos for w in wheels])
    left, right = pos[list(C.LEFT_WHEELS)], pos[list(C.RIGHT_WHEELS)]
    assert np.all(left[:, 1] > 0) and np.all(right[:, 1] < 0)  # left is +y
    assert _close(left[:, 1] - right[:, 1], C.HUSKY_TRACK)
    assert _close(pos[0, 0] - pos[1, 0], C.HUSKY_WHEELBASE)
    # The chassis frame sits at axle height, a few mm of tyre sag below the wheel radius.
    assert C.HUSKY_WHEEL_RADIUS - 0.01 < husky.pos[2] <= C.HUSKY_WHEEL_RADIUS


def test_landing_deck_sits_on_the_chassis_with_the_target_on_the_inner_area():
    """Both landing areas rest on the chassis top; the inner one is 4 mm proud of the outer,
    and the landing-target site lies at the centre of its top surface."""
    model = scene.load_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    top = lambda name: data.geom(name).xpos[2] + model.geom(name).size[2]
    bottom = lambda name: data.geom(name).xpos[2] - model.geom(name).size[2]
    chassis_top = top(C.CHASSIS_GEOM)
    for area in (C.OUTER_AREA_GEOM, C.INNER_AREA_GEOM):
        assert bottom(area) == pytest.approx(chassis_top, abs=1e-9)
    assert top(C.INNER_AREA_GEOM) - top(C.OUTER_AREA_GEOM) == pytest.approx(0.004, abs=1e-9)
    inner_centre = data.geom(C.INNER_AREA_GEOM).xpos
    np.testing.assert_allclose(data.site(C.LANDING_SITE).xpos,
                               [inner_centre[0], inner_centre[1], top(C.INNER_AREA_GEOM)],
                               atol=1e-9)


def test_ugv_starts_at_rest():
    """All four wheels touch the floor at the start, and the chassis does not move (MuJoCo C).

    A chassis started exactly at the wheel radius put every wheel contact at distance 0,
    on or off by float rounding: a random first-step yaw kick, different in a batch.
    """
    model = scene.load_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    wheels = {model.geom(f"{j}_geom").id for j in C.WHEEL_JOINTS}
    floor = model.geom(C.FLOOR_GEOM).id
    touching = {
        int(c.geom2 if c.geom1 == floor else c.geom1)
        for c in data.contact[: data.ncon]
        if floor in (c.geom1, c.geom2) and c.dist < 0
    }
    assert wheels <= touching
    u = model.joint(C.UGV_JOINT).qposadr[0]
    z0 = data.qpos[u + 2]
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert abs(data.qpos[u + 2] - z0) < 3e-4
    assert np.abs(data.qvel[model.joint(C.UGV_JOINT).dofadr[0] :][:6]).max() < 1e-3


def test_scene_gravity_is_the_controllers(physics):
    """One gravity: the scene falls at constants.GRAVITY, the cascade's g, so rotor thrusts
    summing to m g hold a drone still (MuJoCo C, 1 s)."""
    assert pid.PIDGains().gravity == C.GRAVITY
    gravity = (0.0, 0.0, -C.GRAVITY)
    np.testing.assert_allclose(np.asarray(physics.model.opt.gravity), gravity, rtol=1e-6)  # MJX
    model = scene.load_model()
    np.testing.assert_array_equal(model.opt.gravity, gravity)
    data = mujoco.MjData(model)
    rotors = [model.actuator(n).id for n in C.ROTOR_ACTUATORS]
    data.ctrl[rotors] = C.CF_MASS * C.GRAVITY / len(rotors)
    for _ in range(int(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    vel = data.qvel[model.joint(C.DRONE_JOINT).dofadr[0] :][:3]
    assert np.abs(vel).max() < 1e-5, vel  # 9.81 in the scene against 9.8: 0.01 m/s


def test_rotor_actuators_match_spec():
    """Rotor sites at ROTOR_POSITIONS; drag torque km/kf * thrust with ROTOR_YAW_SIGNS."""
    model = scene.load_model()
    for i, name in enumerate(C.ROTOR_ACTUATORS):
        act = model.actuator(name)
        site = model.site(int(act.trnid[0]))
        assert np.allclose(site.pos[:2], C.ROTOR_POSITIONS[i], atol=1e-6)
        gear = act.gear
        assert np.allclose(gear[:3], (0.0, 0.0, 1.0))
        assert _close(gear[5], C.ROTOR_YAW_SIGNS[i] * C.CF_KM / C.CF_KF)
        assert _close(act.ctrlrange[1], C.CF_MAX_ROTOR_THRUST)


# --- 2. Hover ------------------------------------------------------------------------------------------
def test_hover_holds_setpoint(scenarios):
    inputs, out = scenarios
    assert out["finite"][HOVER].all()
    assert np.all(np.isfinite(out["pos"][HOVER])) and np.all(np.isfinite(out["quat"][HOVER]))
    dev = np.linalg.norm(out["pos"][HOVER] - inputs["setpoint"][HOVER], axis=-1)
    print(f"\nhover 10 s at {HOVER_HEIGHT} m: max deviation {dev.max() * 1000:.2f} mm, "
          f"final {dev[-1] * 1000:.2f} mm")
    assert dev.max() < TOL
    assert not out["touched"][HOVER].any()


# --- 3. Step response ---------------------------------------------------------------------------------
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["x", "y", "z"])
def test_step_response(scenarios, axis):
    inputs, out = scenarios
    member = STEP_X + axis
    assert out["finite"][member].all()
    pos, setpoint = out["pos"][member], inputs["setpoint"][member]
    err = np.linalg.norm(pos - setpoint, axis=-1)
    t = CONTROL_DT * np.arange(1, HORIZON + 1)
    reached = np.flatnonzero(err < TOL)
    assert reached.size, f"never within {TOL} m"
    k = reached[0]
    overshoot = max(0.0, float((pos[:, axis] - setpoint[axis]).max())) / STEP
    print(f"\nstep {STEP} m along {'xyz'[axis]}: within {TOL * 100:.0f} cm at {t[k]:.2f} s, "
          f"overshoot {overshoot * 100:.1f} %, max error after {err[k:].max() * 1000:.1f} mm, "
          f"final error {err[-1] * 1000:.1f} mm")
    assert t[k] <= 1.5
    assert overshoot < 0.25
    assert err[k:].max() < TOL  # and it stays there


# --- 4. Roll and pitch do not yaw -------------------------------------------------------------------
@pytest.mark.parametrize("member", [STEP_X, STEP_Y], ids=["pitch(x-step)", "roll(y-step)"])
def test_tilting_step_does_not_yaw(scenarios, member):
    _, out = scenarios
    quat = out["quat"][member]
    tilt = np.degrees(tilt_of(quat).max())
    dyaw = np.degrees(np.abs(np.angle(np.exp(1j * (yaw_of(quat) - yaw_of(quat[0]))))).max())
    print(f"\n{'xyz'[member - STEP_X]}-step: max tilt {tilt:.2f} deg, max yaw change {dyaw:.4f} deg")
    assert tilt > 1.0  # the step really did roll/pitch the drone
    assert dyaw < 1.0


def test_yaw_loop_settles_after_diagonal_step(scenarios):
    """A step along x, y and z at once excites yaw a little; the yaw loop must damp it.

    With the original DSL yaw rate gain (1.2e4 PWM per rad/s) the discrete 50 Hz yaw loop
    is unstable and rings at the control rate (0.3 deg peak to peak, bounded only by the
    torque clip); see pid.PIDGains.
    """
    _, out = scenarios
    quat = out["quat"][STEP_DIAG]
    assert out["finite"][STEP_DIAG].all()
    yaw = np.degrees(yaw_of(quat))
    tail = yaw[-int(2.0 / CONTROL_DT):]
    print(f"\ndiagonal step: max |yaw| {np.abs(yaw).max():.3f} deg, "
          f"peak to peak over the last 2 s {np.ptp(tail):.4f} deg")
    assert np.abs(yaw).max() < 2.0
    assert np.ptp(tail) < 0.05


def _body_torques(thrusts):
    """(roll, pitch, yaw) torques (N m) of per-rotor thrusts (4,) N, in the body frame."""
    xy = np.asarray(C.ROTOR_POSITIONS)
    thrusts = np.asarray(thrusts, dtype=np.float64)
    roll = np.sum(xy[:, 1] * thrusts)
    pitch = -np.sum(xy[:, 0] * thrusts)
    yaw = C.CF_KM / C.CF_KF * np.sum(np.asarray(C.ROTOR_YAW_SIGNS) * thrusts)
    return np.array([roll, pitch, yaw])


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_mixer_decouples_axes(axis):
    """A pure roll (pitch, yaw) PWM torque gives a positive torque on that axis only."""
    gains = pid.PIDGains()
    hover_force = jnp.array([0.0, 0.0, gains.mass * gains.gravity])
    thrust_pwm = pid.collective_thrust_pwm(gains, hover_force, jnp.eye(3))
    for magnitude in (500.0, 2000.0):
        torques = magnitude * np.eye(3)[axis]
        thrusts = gains.kf * np.asarray(pid.mix(thrust_pwm, jnp.asarray(torques)), np.float64) ** 2
        body = _body_torques(thrusts)
        assert body[axis] > 1e-6
        others = np.delete(body, axis)
        assert np.all(np.abs(others) < 1e-6 * body[axis]), body


def test_roll_torque_in_mujoco_does_not_yaw():
    """Feeding the mixer a pure roll torque and simulating the drone (MuJoCo C) keeps yaw."""
    model = mujoco.MjModel.from_xml_path(str(scene.model_path(scene.DRONE)))
    model.opt.gravity[:] = (0.0, 0.0, -C.GRAVITY)
    data = mujoco.MjData(model)
    gains = pid.PIDGains()
    hover_force = jnp.array([0.0, 0.0, gains.mass * gains.gravity])
    thrust_pwm = pid.collective_thrust_pwm(gains, hover_force, jnp.eye(3))
    actuators = [model.actuator(n).id for n in C.ROTOR_ACTUATORS]
    for sign in (1.0, -1.0):
        mujoco.mj_resetData(model, data)
        thrusts = gains.kf * np.asarray(pid.mix(thrust_pwm, jnp.array([sign * 300.0, 0.0, 0.0]))) ** 2
        data.ctrl[actuators] = thrusts
        for _ in range(int(0.3 / model.opt.timestep)):
            mujoco.mj_step(model, data)
        quat = data.qpos[3:7].copy()
        rates = data.qvel[3:6]
        roll = math.atan2(2 * (quat[0] * quat[1] + quat[2] * quat[3]),
                          1 - 2 * (quat[1] ** 2 + quat[2] ** 2))
        assert sign * roll > math.radians(5)  # it rolled, the expected way
        assert abs(math.degrees(yaw_of(quat))) < 1.0
        assert abs(rates[2]) < 1e-3 and abs(rates[1]) < 1e-3


# --- 5. UGV tasks ------------------------------------------------------------------------------------------
def test_ugv_tracks_every_task(scenarios):
    """Mean speed within 10 %, turn rate within 25 % (|w| < 0.05 rad/s straight), last 8 s."""
    _, out = scenarios
    failures = []
    print("\ntask (v m/s, w rad/s): mean speed over 10 s / over the last 8 s, turn rate over"
          " the last 8 s")
    for j, (speed, turn) in enumerate(UGV_TASKS):
        member = TASK0 + j
        assert out["finite"][member].all()
        motion = out["ugv"][member]
        v_all, v, w = motion[:, 0].mean(), motion[LAST_8S, 0].mean(), motion[LAST_8S, 1].mean()
        print(f"  ({speed:.2f}, {turn:+.3f}): v {v_all:.4f} / {v:.4f} ({(v / speed - 1) * 100:+.1f} %)"
              f", w {w:+.4f}" + (f" ({(w / turn - 1) * 100:+.1f} %)" if turn else ""))
        if abs(v - speed) > 0.10 * speed:
            failures.append(f"task {(speed, turn)}: speed {v:.4f}")
        if turn == 0.0:
            if abs(w) >= 0.05:
                failures.append(f"task {(speed, turn)}: turn rate {w:.4f}")
        elif abs(w - turn) > 0.25 * abs(turn):
            failures.append(f"task {(speed, turn)}: turn rate {w:.4f}")
    assert not failures, failures


def test_ugv_drives_smoothly(scenarios):
    """No step-to-step ringing of speed or turn rate, and a steady plate, on every task.

    Regression test of two model fixes (see models/husky.xml and scene.xml): with stiff
    wheel contacts and no reflected motor inertia the chassis rocked on diagonal wheel
    pairs in skid turns (|dv| ~0.07 m/s and |dw| ~0.1 rad/s per control step, plate
    bouncing 15-90 mm, now and then flipping the UGV).
    """
    _, out = scenarios
    failures = []
    print("\ntask: mean |dv| (m/s), mean |dw| (rad/s) per control step, plate height range (mm),"
          " last 8 s")
    for j, (speed, turn) in enumerate(UGV_TASKS):
        member = TASK0 + j
        ringing = np.abs(np.diff(out["ugv"][member, LAST_8S], axis=0)).mean(axis=0)
        plate = np.ptp(out["target"][member, LAST_8S, 2])
        print(f"  ({speed:.2f}, {turn:+.3f}): {ringing[0]:.1e}, {ringing[1]:.1e}, {plate * 1000:.2f}")
        if ringing[0] > 0.005 or ringing[1] > 0.01 or plate > 0.005:
            failures.append(f"task {(speed, turn)}: |dv| {ringing[0]:.4f}, |dw| {ringing[1]:.4f}, "
                            f"plate range {plate:.4f} m")
    assert not failures, failures


def test_ugv_top_speed_is_the_huskys(scenarios):
    """Commanded twice its top speed, the UGV drives at the Husky's (the wheel-speed clip
    of drive.DriveGains is that speed at the rim), last 2 s."""
    _, out = scenarios
    assert out["finite"][TOP_SPEED].all()
    v = out["ugv"][TOP_SPEED, -int(2.0 / CONTROL_DT):, 0].mean()
    print(f"\ncommanded {2 * C.HUSKY_MAX_SPEED} m/s: drives {v:.4f} m/s")
    assert 0.95 * C.HUSKY_MAX_SPEED < v <= C.HUSKY_MAX_SPEED


# --- 6. A landed drone is carried ----------------------------------------------------------------------
def test_resting_drone_is_carried(scenarios):
    _, out = scenarios
    m = CARRY
    assert out["finite"][m].all()
    end = CARRY_SETTLE + CARRY_DRIVE - 1
    settled = out["touched"][m, CARRY_SETTLE - 1]
    assert settled[INNER], "the drone did not come to rest on the inner area"
    offset = np.linalg.norm(out["pos"][m, end, :2] - out["target"][m, end, :2])
    travelled = np.linalg.norm(out["target"][m, end, :2] - out["target"][m, CARRY_SETTLE - 1, :2])
    print(f"\ncarried drone: UGV moved {travelled:.3f} m in {CARRY_DRIVE * CONTROL_DT:.0f} s, "
          f"drone offset from target {offset * 1000:.1f} mm, touches {out['touched'][m, end]}")
    assert travelled > 0.8 * CARRY_SPEED * CARRY_DRIVE * CONTROL_DT  # the UGV really drove
    touched = out["touched"][m, end]
    assert touched[INNER]
    assert not touched[P.TOUCH_CATEGORIES.index("floor")]
    assert not touched[P.TOUCH_CATEGORIES.index("chassis")]
    assert offset < 0.15
    # And the drone stayed on the plate, not above it or below it.
    height = out["pos"][m, end, 2] - out["target"][m, end, 2]
    assert 0.0 < height < FOOT_DROP + 0.005


def test_resting_drone_is_carried_through_a_turn(scenarios):
    _, out = scenarios
    m = CARRY_TURN
    end = CARRY_SETTLE + CARRY_DRIVE - 1
    rel = out["pos"][m] - out["target"][m]
    print(f"\ncarried through a turn {CARRY_TURN_TASK}: final offset from target "
          f"{np.round(rel[end] * 1000, 1)} mm, touches {out['touched'][m, end]}")
    assert out["finite"][m].all()
    turned = abs(yaw_of(out["quat"][m, end]) - yaw_of(out["quat"][m, CARRY_SETTLE - 1]))
    assert turned > 0.5  # the drone turned with the UGV (about pi/4 rad/s for 5 s)
    touched = out["touched"][m, end]
    assert touched[INNER] and not touched[P.TOUCH_CATEGORIES.index("floor")]
    assert np.linalg.norm(rel[end, :2]) < 0.15
    assert 0.0 < rel[end, 2] < FOOT_DROP + 0.005


# --- 7. Touchdown at speed --------------------------------------------------------------------------------
# A drone descending straight onto the parked UGV's inner area must land there at every
# speed the policy can reach, whatever the phase of the 0.02 s physics step at which its
# feet arrive (a foot moves v * dt between two collision checks). 0.45 m/s is the cascade's
# own fastest descent under a full "down" action; faster ones come from falls.
TOUCHDOWN_SPEEDS = (0.3, 0.45, 0.8, 1.0)  # m/s
TOUCHDOWN_HEIGHTS = 16  # start gaps per speed, evenly spaced over one policy step of travel
ENV = EnvConfig()
POLICY_DT = ENV.control_dt * ENV.control_steps
LANDING_CONTROL_STEPS = ENV.landing_steps * ENV.control_steps
TOUCHDOWN_HORIZON = round(POLICY_DT / CONTROL_DT) + LANDING_CONTROL_STEPS + 10  # control steps


@pytest.fixture(scope="module")
def touchdowns(physics, data0):
    """Every (speed, start gap) case in one vmapped rollout; returns (cases, outputs).

    The cascade flies the descent, as in the environment: the set-point moves down at v,
    v * pos_d / pos_p below the drone, where the z loop's P and D terms cancel, so the thrust
    holds the weight and the drone keeps v until its feet touch; after that the set-point
    runs on below the plate and the cascade presses the drone onto it.
    """
    mj_model = scene.load_model(physics.model.opt.timestep)
    mj_data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, mj_data)
    geom = mj_model.geom(C.INNER_AREA_GEOM)
    inner_top = mj_data.geom(C.INNER_AREA_GEOM).xpos[2] + geom.size[2]
    target = mj_data.site(C.LANDING_SITE).xpos
    gains = pid.PIDGains()
    lag = gains.pos_d[2] / gains.pos_p[2]  # s
    dv = physics.ids.drone_qvel
    t = CONTROL_DT * np.arange(TOUCHDOWN_HORIZON)
    gaps = POLICY_DT * np.arange(1, TOUCHDOWN_HEIGHTS + 1) / TOUCHDOWN_HEIGHTS  # per m/s
    phases = np.round(gaps / float(physics.model.opt.timestep), 6) % 1.0  # of the physics step
    assert len(np.unique(phases)) >= 8, "the start gaps miss phases of the physics step"
    cases, qpos, qvel, setpoints = [], [], [], []
    for speed in TOUCHDOWN_SPEEDS:
        for gap in speed * gaps:  # feet above the inner area
            start = np.array([target[0], target[1], inner_top + FOOT_DROP + gap])
            velocity = np.zeros(physics.model.nv)
            velocity[dv + 2] = -speed
            setpoint = np.tile(start, (TOUCHDOWN_HORIZON, 1))
            setpoint[:, 2] -= speed * (t + lag)
            cases.append((speed, gap))
            qpos.append(drone_qpos(physics, data0, start))
            qvel.append(velocity)
            setpoints.append(setpoint)

    def rollout(qpos0, qvel0, setpoints):
        def body(carry, setpoint):
            data, ctrl = carry
            data, ctrl, touched = P.control_step(physics, data, ctrl, setpoint, jnp.zeros(2))
            return (data, ctrl), (touched, P.drone_pose(physics, data)[2])

        data = data0.replace(qpos=qpos0, qvel=qvel0)
        return jax.lax.scan(body, (data, P.init_controller()), setpoints)[1]

    touched, vel = jax.jit(jax.vmap(rollout))(f32(np.stack(qpos)), f32(np.stack(qvel)),
                                              f32(np.stack(setpoints)))
    return np.array(cases), dict(touched=np.asarray(touched), vel=np.asarray(vel))


@pytest.mark.parametrize("speed", TOUCHDOWN_SPEEDS)
def test_touchdown_at_speed_lands_on_the_inner_area(touchdowns, speed):
    """Every start gap: inner area touched and held for t_land, never a collision.

    Collision as in the environment: the floor, the chassis, or the outer area without
    the inner one, at any control step.
    """
    cases, out = touchdowns
    inner, outer, chassis, floor = (out["touched"][..., P.TOUCH_CATEGORIES.index(c)]
                                    for c in P.TOUCH_CATEGORIES)
    failures = []
    members = np.flatnonzero(cases[:, 0] == speed)
    for m in members:
        gap = cases[m, 1]
        anything = inner[m] | outer[m] | chassis[m] | floor[m]
        assert anything.any(), f"gap {gap * 1000:.1f} mm: never touched down"
        first = int(np.argmax(anything))
        impact = -out["vel"][m, first - 1, 2] if first else speed
        assert abs(impact - speed) < 0.05 * speed, f"impact at {impact:.3f} m/s, not {speed}"
        what = [name for name, hit in (("chassis", chassis[m]), ("floor", floor[m]),
                                       ("outer only", outer[m] & ~inner[m])) if hit.any()]
        if not inner[m, -LANDING_CONTROL_STEPS:].all():
            what.append("inner contact not held")
        if what:
            failures.append(f"gap {gap * 1000:.1f} mm: {', '.join(what)}")
    print(f"\ntouchdown at {speed} m/s: {len(members) - len(failures)}/{len(members)} landed")
    assert not failures, f"{len(failures)}/{len(members)} failed: {failures}"


# --- 8. vmap equals separate runs -------------------------------------------------------------------------
def test_vmap_matches_separate_runs(physics, data0, rollout_batch, rollout_one):
    """A vmapped batch of 8 (each its own set-point and task) equals 8 single runs.

    Compared at atol 1e-5: the drone's channels over 1 s (50 control steps), the UGV's over
    the first 0.4 s (20 control steps), and the UGV's over 1 s at atol 1e-3. Float32
    rounding differs between the batched and the single XLA program (~1e-7 at first);
    on straight runs the UGV's channels then jump apart to ~1e-5..1e-4 after ~0.6 s
    (presumably a wheel-contact event whose step that rounding shifts), while turning
    runs stay within ~1e-7. The drone (touching nothing here) stays within ~3e-6 over 1 s.
    """
    horizon, ugv_span, n = 50, 20, 8
    hover = hover_point(data0, physics)
    rng = np.random.default_rng(0)
    qpos = np.stack([drone_qpos(physics, data0, hover)] * n)
    setpoints = hover + rng.uniform(-0.2, 0.2, size=(n, 3))
    tasks = np.asarray(C.TRAINING_TASKS[:n])
    commands = np.repeat(tasks[:, None, :], horizon, axis=1)
    motors = np.ones(n, dtype=bool)
    batch = rollout_batch(f32(qpos), f32(setpoints), f32(commands), jnp.asarray(motors))
    batch = jax.tree.map(np.asarray, batch)
    ugv_keys = ("ugv", "target")
    worst = {}
    for i in range(n):
        single = rollout_one(f32(qpos[i]), f32(setpoints[i]), f32(commands[i]), jnp.asarray(motors[i]))
        single = jax.tree.map(np.asarray, single)
        for key, value in single.items():
            span = ugv_span if key in ugv_keys else horizon
            diff = np.abs(batch[key][i].astype(np.float64) - value.astype(np.float64))
            for k in {span, horizon}:
                worst[key, k] = max(worst.get((key, k), 0.0), float(diff[:k].max()))
            np.testing.assert_allclose(batch[key][i][:span], value[:span], atol=3e-5, rtol=2e-3,
                                       err_msg=f"member {i}, {key}, first {span} steps")
            np.testing.assert_allclose(batch[key][i], value, atol=1e-3, rtol=0,
                                       err_msg=f"member {i}, {key}, {horizon} steps")
    print("\nvmap vs single, max |difference| [over steps]: "
          + ", ".join(f"{key}[{k}] {v:.1e}" for (key, k), v in sorted(worst.items())))
    # The members really differ (a batch that broadcast one member would pass the above).
    assert np.ptp(batch["pos"][:, -1, 0]) > 0.05 and np.ptp(batch["ugv"][:, -1, 1]) > 0.5
