"""The air near the deck (``mjx_landing.sim.aero``): ground effect and rotor drag against a
numpy port of gym-pybullet-drones' ``BaseAviary._groundEffect`` / ``_drag``, the motor lag's
time constant, and their physical responses in MJX (open-loop hover over the deck, a coast).

Cost: the formula tests are eager JAX on small arrays; the MJX flights share one compiled
stepping loop of a single environment (``open_loop_program``), the env test two envs' steps.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx
from scipy.spatial.transform import Rotation

from mjx_landing import constants as C
from mjx_landing.sim import aero
from mjx_landing.sim import plant as P
from mjx_landing.task import env as env_module
from mjx_landing.task import randomize
from mjx_landing.task.config import EnvConfig
from mjx_landing.task.env import LandingEnv
from mjx_landing.training.config import PRESETS

# --- gym-pybullet-drones, ported to numpy (BaseAviary with cf2x.urdf) ---------------------
KF, GND_EFF_COEFF, PROP_RADIUS = 3.16e-10, 11.36859, 2.31348e-2
DRAG_COEFF = np.array([9.1785e-7, 9.1785e-7, 10.311e-7])
MAX_RPM = math.sqrt(2.25 * 9.8 * 0.027 / (4 * KF))
MAX_THRUST = 4 * KF * MAX_RPM**2
GND_EFF_H_CLIP = 0.25 * PROP_RADIUS * np.sqrt((15 * MAX_RPM**2 * KF * GND_EFF_COEFF) / MAX_THRUST)


def gpd_ground_effect(rpm, prop_heights, rpy):
    prop_heights = np.clip(prop_heights, GND_EFF_H_CLIP, np.inf)
    gnd_effects = np.array(rpm**2) * KF * GND_EFF_COEFF * (PROP_RADIUS / (4 * prop_heights)) ** 2
    if np.abs(rpy[0]) < np.pi / 2 and np.abs(rpy[1]) < np.pi / 2:
        return gnd_effects
    return np.zeros(4)


def gpd_drag(rpm, quat_xyzw, vel):
    base_rot = Rotation.from_quat(quat_xyzw).as_matrix()
    drag_factors = -1 * DRAG_COEFF * np.sum(np.array(2 * np.pi * rpm / 60))
    return np.dot(base_rot.T, drag_factors * np.array(vel))


def wxyz(rotation: Rotation):
    x, y, z, w = rotation.as_quat()
    return np.array([w, x, y, z])


ROTATIONS = [Rotation.identity(), Rotation.from_euler("xyz", [0.3, -0.2, 1.1]),
             Rotation.from_euler("xyz", [1.7, 0.1, 0.0]), Rotation.from_euler("xyz", [0.2, -2.0, 3.0])]


def test_height_clip_is_gym_pybullet_drones():
    assert aero.GROUND_EFFECT_HEIGHT_CLIP == pytest.approx(GND_EFF_H_CLIP, rel=1e-12)
    assert 0.03 < GND_EFF_H_CLIP < 0.04  # m: the clip is not 0


@pytest.mark.parametrize("rotation", ROTATIONS, ids=["level", "tilted", "rolled-over", "pitched-over"])
def test_ground_effect_matches_gym_pybullet_drones(rotation):
    rng = np.random.default_rng(0)
    heights = np.concatenate([np.geomspace(5e-4, 0.5, 40), [1.0, 3.0]])  # m, below and beyond the clip
    for rpm in (np.full(4, 0.0), np.full(4, C.CF_HOVER_RPM), rng.uniform(0, MAX_RPM, 4)):
        for h in heights:
            hs = h * np.array([1.0, 1.3, 0.7, 2.0])
            want = gpd_ground_effect(rpm, hs, rotation.as_euler("xyz"))
            got = np.asarray(aero.ground_effect(jnp.asarray(rpm, jnp.float32), jnp.asarray(hs, jnp.float32),
                                                jnp.asarray(wxyz(rotation), jnp.float32), GND_EFF_COEFF))
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)
    assert np.any(want > 0) == (abs(rotation.as_euler("xyz")[0]) < np.pi / 2
                                and abs(rotation.as_euler("xyz")[1]) < np.pi / 2)


@pytest.mark.parametrize("rotation", ROTATIONS[:2], ids=["level", "tilted"])
def test_drag_matches_gym_pybullet_drones(rotation):
    rng = np.random.default_rng(1)
    for _ in range(50):
        rpm, vel = rng.uniform(0, MAX_RPM, 4), rng.uniform(-3, 3, 3)
        want = gpd_drag(rpm, rotation.as_quat(), vel)
        got = np.asarray(aero.rotor_drag(jnp.asarray(rpm, jnp.float32), jnp.asarray(wxyz(rotation), jnp.float32),
                                         jnp.asarray(vel, jnp.float32), C.CF_DRAG_COEFF_XY, C.CF_DRAG_COEFF_Z))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.max(np.abs(want)))


def test_motor_lag_reaches_63_percent_after_one_time_constant():
    tau, dt = 0.1, 0.02
    rpm, command = jnp.zeros(4), jnp.full(4, 20_000.0)
    reached = []
    for _ in range(20):
        rpm = aero.motor_lag(rpm, command, tau, dt)
        reached.append(float(rpm[0]) / 20_000.0)
    first = next(i + 1 for i, r in enumerate(reached) if r >= 1 - math.exp(-1) - 1e-6)
    assert abs(first * dt - tau) <= dt  # within one physics step of tau
    assert reached[-1] < 1.0 and reached[-1] > 0.98


def test_rotor_heights_over_the_deck_and_the_floor():
    deck = aero.Deck(centres=((0.0, 0.0, 0.255), (0.0, 0.0, 0.259)), half_sizes=((0.3, 0.3), (0.15, 0.15)))
    ugv_pos = jnp.array([1.0, 2.0, 0.159])
    tilt = Rotation.from_euler("xyz", [0.1, 0.0, 0.4])
    lever = tilt.apply([0.0, 0.0, 0.259 + 0.05])  # 5 cm above the inner area's centre, along its normal
    rotors = jnp.asarray(np.stack([np.asarray(ugv_pos) + lever,  # over the inner area
                                   np.asarray(ugv_pos) + tilt.apply([0.25, 0.0, 0.255 + 0.03]),  # outer
                                   [3.0, 3.0, 0.7],  # beside the UGV: the floor
                                   np.asarray(ugv_pos) + tilt.apply([0.0, 0.0, 0.1])]), jnp.float32)  # under it
    h = np.asarray(aero.rotor_heights(rotors, ugv_pos, jnp.asarray(wxyz(tilt), jnp.float32), deck))
    np.testing.assert_allclose(h[:3], [0.05, 0.03, 0.7], atol=1e-5)
    assert h[3] == pytest.approx(float(rotors[3, 2]), abs=1e-6)  # below the deck: the floor counts


# --- Physical responses in MJX ------------------------------------------------------------
HOVER_THRUST = C.CF_MASS * C.GRAVITY / 4  # N per rotor


OPEN_LOOP_STEPS = 50  # physics steps (1 s), the longest flight below; shorter ones are its start
OPEN_LOOP_EFFECTS = aero.Effects(ground_effect=True, drag=True)
"""The open-loop flight's physics: both effects traced, an effect off by its zero coefficient
(the zero factors of a suite's union program; the env test below shows them bit for bit the
physics without the effect), so that every flight here runs one compiled program."""


@functools.cache
def open_loop_program():
    """The jitted flight ``(position (3,), velocity (3,), coefficients) -> positions and
    velocities (OPEN_LOOP_STEPS, 3)``: a constant hover thrust, the UGV parked, the rotors
    at the hover speed."""
    physics = P.make_physics(effects=OPEN_LOOP_EFFECTS)
    data0 = mjx.make_data(physics.model)
    q, v = physics.ids.drone_qpos, physics.ids.drone_qvel
    command = jnp.full(4, HOVER_THRUST, jnp.float32)

    @jax.jit
    def run(position, velocity, coeffs):
        qpos = data0.qpos.at[q:q + 3].set(position).at[q + 3:q + 7].set(jnp.array([1.0, 0, 0, 0]))
        data = data0.replace(qpos=qpos, qvel=data0.qvel.at[v:v + 3].set(velocity))
        data = data.replace(ctrl=data.ctrl.at[jnp.asarray(physics.ids.rotor_actuators)].set(command))

        def step(carry, _):
            d, rpm = carry
            d, rpm = P.apply_air(physics, d, rpm, command, coeffs)
            d = mjx.step(physics.model, d)
            return (d, rpm), (d.qpos[q:q + 3], d.qvel[v:v + 3])

        return jax.lax.scan(step, (data, P.init_controller().rotor_rpm), None, length=OPEN_LOOP_STEPS)[1]

    return run


def open_loop(effects, position, velocity, steps):
    """The drone's (steps, 3) positions and velocities at a constant hover thrust, from
    ``position`` and ``velocity``, the UGV parked, with ``effects``' nominal coefficients."""
    assert steps <= OPEN_LOOP_STEPS and not effects.motor_lag
    nominal = aero.nominal_aero()
    coeffs = nominal.replace(ground_effect=nominal.ground_effect if effects.ground_effect else 0.0,
                             drag_xy=nominal.drag_xy if effects.drag else 0.0,
                             drag_z=nominal.drag_z if effects.drag else 0.0,
                             motor_tau=0.0)
    pos, vel = open_loop_program()(jnp.asarray(position, jnp.float32), jnp.asarray(velocity, jnp.float32), coeffs)
    return np.asarray(pos[:steps]), np.asarray(vel[:steps])


def deck_top():
    """The UGV's (x, y) and the height of the deck's top at the start (the UGV parked)."""
    physics = P.make_physics()
    ugv_pos, _, _, _ = P.ugv_pose(physics, mjx.make_data(physics.model))
    return float(ugv_pos[0]), float(ugv_pos[1]), float(ugv_pos[2]) + max(c[2] for c in physics.deck.centres)


def test_ground_effect_lifts_a_hovering_drone_near_the_deck():
    x, y, top = deck_top()
    start = (x, y, top + 0.02)  # rotors 2 cm above the inner area
    on, _ = open_loop(aero.Effects(ground_effect=True), start, (0, 0, 0), 10)
    off, _ = open_loop(aero.Effects(), start, (0, 0, 0), 10)
    assert on[-1, 2] - start[2] > 0.01  # climbs over 0.2 s
    assert abs(off[-1, 2] - start[2]) < 2e-3  # holds: the thrust is the hover thrust
    high, _ = open_loop(aero.Effects(ground_effect=True), (x + 2.0, y, 1.0), (0, 0, 0), 10)
    assert abs(high[-1, 2] - 1.0) < 2e-3  # 1 m up, the ground effect is negligible


def test_rotor_drag_slows_a_coasting_drone_as_the_coefficient_predicts():
    steps, dt = 50, 0.02
    _, on = open_loop(aero.Effects(drag=True), (0.0, 2.0, 1.5), (1.0, 0, 0), steps)
    _, off = open_loop(aero.Effects(), (0.0, 2.0, 1.5), (1.0, 0, 0), steps)
    rate = C.CF_DRAG_COEFF_XY * 4 * 2 * math.pi * C.CF_HOVER_RPM / 60 / C.CF_MASS  # 1/s
    assert on[-1, 0] == pytest.approx(math.exp(-rate * steps * dt), rel=0.01)
    assert off[-1, 0] == pytest.approx(1.0, abs=1e-4)


def test_motor_lag_delays_the_thrust_in_mjx():
    lagged = aero.Aero(ground_effect=C.CF_GROUND_EFFECT_COEFF, drag_xy=C.CF_DRAG_COEFF_XY,
                       drag_z=C.CF_DRAG_COEFF_Z, motor_tau=0.1)
    physics = P.make_physics(effects=aero.Effects(motor_lag=True))
    data = mjx.make_data(physics.model)
    command = jnp.full(4, 2 * HOVER_THRUST, jnp.float32)
    data, rpm = P.apply_air(physics, data, jnp.full(4, C.CF_HOVER_RPM), command, lagged)
    thrust = np.asarray(data.ctrl[jnp.asarray(physics.ids.rotor_actuators)])
    assert np.all(thrust > HOVER_THRUST) and np.all(thrust < 2 * HOVER_THRUST * 0.8)
    np.testing.assert_allclose(np.asarray(rpm), np.sqrt(thrust / C.CF_KF), rtol=1e-5)


# --- In the landing env: config fields, draws, one program with and without -----------------
AIR = EnvConfig(ground_effect=True, rotor_drag=True, motor_tau=C.CF_MOTOR_TAU)


def test_the_air_is_off_in_the_paper_and_smoke_presets_and_on_in_the_default_and_robust():
    for name in ("paper", "smoke"):
        e = PRESETS[name].env
        assert (e.ground_effect, e.rotor_drag, e.motor_tau) == (False, False, None), name
        assert env_module.air_effects(e) == aero.Effects(), name
    default = PRESETS["default"].env
    assert (default.ground_effect, default.rotor_drag, default.motor_tau) == (True, True, C.CF_MOTOR_TAU)
    assert (default.ground_effect_scale, default.drag_scale, default.motor_tau_scale) == (None, None, None)
    e = PRESETS["robust"].env
    for env in (default, e):
        assert env_module.air_effects(env) == aero.Effects(ground_effect=True, drag=True, motor_lag=True)
    assert (e.ground_effect_scale, e.drag_scale, e.motor_tau_scale) == ((0.5, 1.5), (0.5, 2.0), (0.5, 4.0))
    nominal = randomize.nominal(e)  # the effects are physics: kept; their scales are randomisations
    assert (nominal.ground_effect, nominal.rotor_drag, nominal.motor_tau) == (True, True, C.CF_MOTOR_TAU)
    assert (nominal.ground_effect_scale, nominal.drag_scale, nominal.motor_tau_scale) == (None, None, None)


def test_the_episodes_air_is_the_drawn_coefficients_and_zero_where_an_effect_is_off():
    robust = PRESETS["robust"].env
    keys = jax.random.split(jax.random.PRNGKey(4), 500)
    draw = jax.vmap(lambda k, c=robust: randomize.episode_air(randomize.draw(c, k, jnp.zeros(2), 0.8)))
    air = jax.tree.map(np.asarray, jax.jit(draw)(keys))
    for got, nominal, (lo, hi) in ((air.ground_effect, C.CF_GROUND_EFFECT_COEFF, robust.ground_effect_scale),
                                   (air.drag_xy, C.CF_DRAG_COEFF_XY, robust.drag_scale),
                                   (air.drag_z, C.CF_DRAG_COEFF_Z, robust.drag_scale),
                                   (air.motor_tau, C.CF_MOTOR_TAU, robust.motor_tau_scale)):
        ratio = got / nominal
        assert lo - 1e-6 <= ratio.min() < lo + 0.05 and hi - 0.05 < ratio.max() <= hi + 1e-6
    still = randomize.episode_air(randomize.draw(EnvConfig(), keys[0], jnp.zeros(2), 0.8))
    assert [float(x) for x in (still.ground_effect, still.drag_xy, still.drag_z, still.motor_tau)] == [0.0] * 4
    fixed = randomize.episode_air(randomize.draw(AIR, keys[0], jnp.zeros(2), 0.8))
    np.testing.assert_allclose([fixed.ground_effect, fixed.drag_xy, fixed.motor_tau],
                               [C.CF_GROUND_EFFECT_COEFF, C.CF_DRAG_COEFF_XY, C.CF_MOTOR_TAU], rtol=1e-6)


def test_one_program_with_the_air_runs_still_air_episodes_as_the_env_without_it():
    """The env with all three effects traced, its episodes drawn with every effect off (the
    zero factors of a suite's union program), against the env without them: equal bit for
    bit over 3 s of random actions; with the effects drawn on, the flight differs."""
    envs = {"off": LandingEnv(EnvConfig()), "air": LandingEnv(AIR)}
    assert envs["off"].physics.effects == aero.Effects() and envs["air"].physics.effects.any()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    tasks = jnp.asarray(C.TRAINING_TASKS[:3], jnp.float32)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (15, 3, 3), minval=-1.0)
    still = jax.vmap(lambda k, t: envs["air"].draw_domain(k, t, EnvConfig()))(keys, tasks)
    flown = {}
    for name, env, domains in (("off", envs["off"], None), ("still", envs["air"], still), ("air", envs["air"], None)):
        reset = jax.jit(jax.vmap(env.reset_with_task))
        state = reset(keys, tasks) if domains is None else reset(keys, tasks, domains)
        step = jax.jit(jax.vmap(env.step))
        for a in actions:
            state = step(state, a)
        flown[name] = np.asarray(state.pipeline_state.qpos)
    np.testing.assert_array_equal(flown["still"], flown["off"])
    assert np.abs(flown["air"] - flown["off"]).max() > 1e-4


def test_eval_still_air_turns_off_the_air_a_policy_trained_with():
    """A default-preset policy evaluates in its own air; ``--still-air`` evaluates it in the
    paper's physics, and an air flag beside it is refused."""
    from mjx_landing.evaluation import inputs
    from mjx_landing.evaluation.config import EvalConfig

    trained = PRESETS["default"].env
    assert trained.ground_effect and trained.rotor_drag and trained.motor_tau
    as_trained = inputs.configured(trained, inputs.flag_overrides(EvalConfig(), trained))
    assert (as_trained.ground_effect, as_trained.rotor_drag, as_trained.motor_tau) == (True, True, trained.motor_tau)
    still = inputs.configured(trained, inputs.flag_overrides(EvalConfig(still_air=True), trained))
    assert (still.ground_effect, still.rotor_drag, still.motor_tau) == (False, False, None)
    with pytest.raises(inputs.EvalInputError, match="--still-air turns the air off"):
        inputs.check_flags(EvalConfig(still_air=True, motor_tau=0.01))
