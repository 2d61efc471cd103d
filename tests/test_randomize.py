"""Per-episode randomisation (``mjx_landing.task.randomize``): each one acts, and off is off.

Compile time dominates, so one batch of 22 environments in one compiled program (every
randomisation on, domains handed in per row) serves every dynamic test, beside the same 22
rows in the unrandomised env (the same batch shape: XLA's float32 rounding may differ
between shapes). Rows of the randomised batch:

| rows  | what                                                                          |
|-------|-------------------------------------------------------------------------------|
| 0-8   | zero-width draws (and a command change to the task it has): the off batch's twin |
| 9, 10 | delay 2 / no delay with the actions shifted 2 steps later                     |
| 11    | row 0 with observation noise sigma 0.05 m, 0.2 m/s                            |
| 12    | row 4 (task 0.2 m/s, 0) with a command change to (0.2, +pi/4) at step 8       |
| 13-17 | hold position on a parked UGV: mass x0.8, x1.2, thrust x0.9, x1.1, nominal    |
| 18,19 | row 6 (task 0.3 m/s, -pi/4) with tyre friction 0.5 / 1.0                      |
| 20,21 | delay 1 / no delay with the actions shifted 1 step later                      |
"""

import dataclasses
import io
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_landing import constants as C
from mjx_landing.cli import parse
from mjx_landing.cli import train as train_cli
from mjx_landing.evaluation import inputs, suite
from mjx_landing.evaluation.config import EvalConfig
from mjx_landing.policy import export
from mjx_landing.sim import plant as P
from mjx_landing.sim import scene
from mjx_landing.task import randomize, wrappers
from mjx_landing.task.config import EnvConfig, check_ranges
from mjx_landing.task.env import LandingEnv
from mjx_landing.training.config import PRESETS, train_config_from_dict

BATCH = 22
STEPS = 60  # policy steps (12 s)
# Every randomisation in the program; the rows' domains are handed in.
ON = EnvConfig(action_delay=(0, 2), obs_noise_pos=(0.0, 0.1), obs_noise_vel=(0.0, 0.1),
               mass_scale=(0.8, 1.2), thrust_scale=(0.9, 1.1), wheel_friction=(0.5, 1.0),
               command_change_prob=0.5)
HOLD = range(13, 18)
SCALES = {13: (0.8, 1.0), 14: (1.2, 1.0), 15: (1.0, 0.9), 16: (1.0, 1.1), 17: (1.0, 1.0)}  # (mass, thrust)
# The tests of the one batch share one worker, so that it is stepped once per run of the suite.
ONE_BATCH = pytest.mark.xdist_group("randomize_runs")


def zero_width(config: EnvConfig, nominal_friction: float) -> EnvConfig:
    """``config``'s randomisations at zero width on their neutral values."""
    return dataclasses.replace(config, action_delay=(0, 0), obs_noise_pos=(0.0, 0.0),
                               obs_noise_vel=(0.0, 0.0), mass_scale=(1.0, 1.0), thrust_scale=(1.0, 1.0),
                               wheel_friction=(nominal_friction,) * 2, command_change_prob=1.0,
                               command_change_steps=(5, 5))


@pytest.fixture(scope="module")
def env():
    return LandingEnv(ON)


@pytest.fixture(scope="module")
def off_env():
    return LandingEnv(EnvConfig())


def _loop(env, states, actions_at):
    """Steps the jitted vmapped env ``STEPS`` times; ``actions_at(t, states)`` (B, 3)."""
    step = jax.jit(jax.vmap(env.step))
    out = []
    for t in range(STEPS):
        states = step(states, actions_at(t, states))
        out.append(jax.tree.map(np.asarray, {
            "obs": states.obs, "reward": states.reward, "done": states.done,
            "qpos": states.pipeline_state.qpos, "task": states.info["task"],
            "assigned": states.info["assigned_task"], "metrics": states.metrics,
            "ugv": jax.vmap(lambda d: P.ugv_motion(env.physics, d))(states.pipeline_state),
            "true_obs": jax.vmap(env._observation)(states.pipeline_state, states.info["task"]),
            "integral_z": states.info["controller"].pid.pos_integral[:, 2],
        }))
    return states, jax.tree.map(lambda *x: np.stack(x), *out), step


@pytest.fixture(scope="module")
def runs(env, off_env):
    """The off batch and the randomised batch (module docstring), stepped ``STEPS`` times."""
    tasks = jnp.asarray(C.TRAINING_TASKS, jnp.float32)  # (9, 2)
    keys = jax.random.split(jax.random.PRNGKey(0), 9)
    open_loop = np.asarray(jax.random.uniform(jax.random.PRNGKey(1), (STEPS, 9, 3), minval=-1.0))
    ones = lambda x, n: [x] * n
    rows_task = [*tasks, tasks[0], tasks[0], tasks[0], tasks[4], *ones(jnp.zeros(2), 5), tasks[6],
                 tasks[6], tasks[0], tasks[0]]
    rows_key = [*keys, keys[0], keys[0], keys[0], keys[4], *ones(keys[0], 5), keys[6], keys[6], keys[0], keys[0]]
    row_tasks, row_keys = jnp.stack(rows_task), jnp.stack(rows_key)
    zero = zero_width(ON, off_env.nominal_wheel_friction)
    d = jax.tree.map(np.array, jax.jit(jax.vmap(lambda k, t: env.draw_domain(k, t, zero)))(row_keys, row_tasks))
    d.change_task[:] = np.asarray(row_tasks)  # rows 0-8: the change keeps the task
    d.change_step[9:] = randomize.NEVER
    d.action_delay[[9, 20]] = [2, 1]
    d.obs_noise[11] = [0.05, 0.2]
    d.change_step[12], d.change_task[12] = 8, [0.2, math.pi / 4]
    for row, (mass, thrust) in SCALES.items():
        d.mass_scale[row], d.thrust_scale[row] = mass, thrust
    d.wheel_friction[[18, 19]] = [0.5, 1.0]
    domains = jax.tree.map(jnp.asarray, d)

    def delayed_rows(k):  # the open-loop actions of row 0, k steps later
        return np.concatenate([np.zeros((k, 3)), open_loop[:STEPS - k, 0]])

    plan = np.zeros((STEPS, BATCH, 3))
    plan[:, :9] = open_loop
    plan[:, [9, 11, 20]] = open_loop[:, [0]]
    plan[:, 10], plan[:, 21] = delayed_rows(2), delayed_rows(1)
    plan[:, 12], plan[:, [18, 19]] = open_loop[:, 4], open_loop[:, [6]]
    s0 = jax.jit(jax.vmap(env.reset_with_task))(row_keys, row_tasks, domains)
    q = env.physics.ids.drone_qpos
    hold = np.asarray(s0.pipeline_state.qpos[:, q:q + 3])

    def actions(t, states):
        pos = np.asarray(states.pipeline_state.qpos[:, q:q + 3])
        a = plan[t].copy()
        a[list(HOLD)] = np.clip((hold[list(HOLD)] - pos[list(HOLD)]) / ON.action_limit, -1.0, 1.0)
        return jnp.asarray(a, jnp.float32)

    off0 = jax.jit(jax.vmap(off_env.reset_with_task))(row_keys, row_tasks)
    _, off, _ = _loop(off_env, off0, lambda t, s: jnp.asarray(plan[t], jnp.float32))
    last, on, step = _loop(env, s0, actions)
    return {"off": off, "off0": off0, "on": on, "on0": s0, "last": last, "step": step, "hold": hold,
            "domains": d, "plan": plan}


# --- Off is off -----------------------------------------------------------------------------
def test_paper_default_and_smoke_presets_randomise_nothing():
    for name in ("paper", "default", "smoke"):
        env = PRESETS[name].env
        assert randomize.active(env) == (), name
        assert randomize.nominal(env) == dataclasses.replace(env, task_jitter=(0.0, 0.0)), name
    off = EnvConfig()
    assert (off.start_radius, off.start_elevation, off.start_azimuth) == ((3.0, 3.0), (math.pi / 8,) * 2,
                                                                           (math.pi / 2,) * 2)
    assert off.tasks == C.TRAINING_TASKS and off.task_box is None


def test_nominal_keeps_a_fixed_start_pose_and_fixes_a_ranged_one_at_the_papers():
    fixed = EnvConfig(start_radius=0.1, start_elevation=math.pi / 2, mass_scale=(0.8, 1.2))
    kept = randomize.nominal(fixed)
    assert (kept.start_radius, kept.start_elevation) == ((0.1, 0.1), (math.pi / 2, math.pi / 2))
    assert kept.mass_scale is None
    robust = randomize.nominal(PRESETS["robust"].env)
    off = EnvConfig()
    assert (robust.start_radius, robust.start_elevation, robust.start_azimuth) == (
        off.start_radius, off.start_elevation, off.start_azimuth)
    assert randomize.active(robust) == ()


def test_robust_preset_holds_the_issue_ranges_on_the_default_ppo_settings():
    robust, default = PRESETS["robust"], PRESETS["default"]
    e = robust.env
    assert (e.start_radius, e.start_elevation, e.start_azimuth) == ((1.5, 5.0), (0.15, 1.2), (0.0, 2 * math.pi))
    assert (e.action_delay, e.obs_noise_pos, e.obs_noise_vel) == ((0, 2), (0.0, 0.05), (0.0, 0.05))
    assert (e.mass_scale, e.thrust_scale, e.wheel_friction) == ((0.8, 1.2), (0.9, 1.1), (0.5, 1.0))
    assert e.task_box == ((0.0, 0.4), (-1.0, 1.0)) and e.command_change_prob == 0.5
    assert e.boundary > e.start_radius[1] + math.sqrt(3) * e.start_deviation  # no start out of bounds
    assert robust.ppo == default.ppo
    assert set(randomize.active(e)) == set(randomize.switches())
    check_ranges(e)


@ONE_BATCH
def test_zero_width_ranges_give_the_episode_without_randomisation_bit_for_bit(runs):
    """Rows 0-8: every randomisation in the program, each drawn from a zero-width range at
    its neutral value (a command change at step 5 to the task it has), against the env
    with all of them off, under the same keys and actions: every number equal."""
    off, on = runs["off"], runs["on"]
    np.testing.assert_array_equal(np.asarray(runs["on0"].obs[:9]), np.asarray(runs["off0"].obs[:9]))
    for name in ("obs", "reward", "done", "qpos", "task"):
        np.testing.assert_array_equal(on[name][:, :9], off[name][:, :9], err_msg=name)
    for name, values in off["metrics"].items():
        np.testing.assert_array_equal(on["metrics"][name][:, :9], values[:, :9], err_msg=name)
    assert off["done"][:, :9].any(), "no episode ended: the comparison covers no termination"


def test_neutral_draws_are_neutral(off_env):
    zero = zero_width(EnvConfig(), off_env.nominal_wheel_friction)
    task = jnp.array([0.2, 0.5])
    for config in (EnvConfig(), dataclasses.replace(zero, command_change_prob=0.0)):
        d = randomize.draw(config, jax.random.PRNGKey(3), task, off_env.nominal_wheel_friction)
        np.testing.assert_array_equal(d.start_pose, np.float32([3.0, math.pi / 8, math.pi / 2]))
        assert int(d.action_delay) == 0 and not np.any(d.obs_noise)
        assert float(d.mass_scale) == float(d.thrust_scale) == 1.0
        assert float(d.wheel_friction) == np.float32(off_env.nominal_wheel_friction)
        assert int(d.change_step) == randomize.NEVER


@ONE_BATCH
def test_the_randomised_step_compiles_once_for_every_draw(runs):
    """60 steps of 22 environments with 22 different domains: one program."""
    assert runs["step"]._cache_size() == 1


# --- Each one acts -------------------------------------------------------------------------
def test_draws_fill_their_ranges_deterministically():
    cfg = PRESETS["robust"].env
    keys = jax.random.split(jax.random.PRNGKey(5), 2000)
    draw = jax.jit(jax.vmap(lambda k: randomize.draw(cfg, k, jnp.array([0.2, 0.0]), 0.8)))
    d, again = jax.tree.map(np.asarray, draw(keys)), jax.tree.map(np.asarray, draw(keys))
    jax.tree.map(np.testing.assert_array_equal, d, again)
    ranges = {"radius": (d.start_pose[:, 0], cfg.start_radius), "elevation": (d.start_pose[:, 1], cfg.start_elevation),
              "azimuth": (d.start_pose[:, 2], cfg.start_azimuth), "noise_pos": (d.obs_noise[:, 0], cfg.obs_noise_pos),
              "noise_vel": (d.obs_noise[:, 1], cfg.obs_noise_vel), "mass": (d.mass_scale, cfg.mass_scale),
              "thrust": (d.thrust_scale, cfg.thrust_scale), "friction": (d.wheel_friction, cfg.wheel_friction),
              "ground_effect": (d.ground_effect_scale, cfg.ground_effect_scale), "drag": (d.drag_scale, cfg.drag_scale),
              "motor_tau": (d.motor_tau / cfg.motor_tau, cfg.motor_tau_scale)}
    for name, (x, (lo, hi)) in ranges.items():
        span = hi - lo
        assert x.min() >= lo - 1e-6 and x.max() <= hi + 1e-6, name
        assert x.min() < lo + 0.02 * span and x.max() > hi - 0.02 * span, name  # the whole range
    assert sorted(np.unique(d.action_delay)) == [0, 1, 2]
    assert all(500 < np.sum(d.action_delay == k) < 830 for k in (0, 1, 2))
    changed = d.change_step != randomize.NEVER
    assert 900 < changed.sum() < 1100  # half of the episodes
    assert d.change_step[changed].min() == 5 and d.change_step[changed].max() == 40
    (v0, v1), (w0, w1) = cfg.task_box
    assert np.all((d.change_task[:, 0] >= v0) & (d.change_task[:, 0] <= v1))
    assert np.all((d.change_task[:, 1] >= w0) & (d.change_task[:, 1] <= w1))
    assert len(np.unique(d.noise_key, axis=0)) == 2000
    # One stream per quantity: switching the mass off leaves every other draw as it was.
    fixed = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k: randomize.draw(
        dataclasses.replace(cfg, mass_scale=None), k, jnp.array([0.2, 0.0]), 0.8)))(keys))
    np.testing.assert_array_equal(fixed.start_pose, d.start_pose)
    np.testing.assert_array_equal(fixed.thrust_scale, d.thrust_scale)
    assert np.all(fixed.mass_scale == 1.0)


def test_a_share_of_the_starts_is_the_papers_pose_and_the_rest_the_ranges_own_draws():
    cfg = PRESETS["robust"].env
    keys = jax.random.split(jax.random.PRNGKey(6), 2000)

    def poses(c):
        return np.asarray(jax.jit(jax.vmap(lambda k: randomize.draw(c, k, jnp.array([0.2, 0.0]), 0.8).start_pose))(keys))

    mixed, ranged = poses(cfg), poses(dataclasses.replace(cfg, paper_start_prob=0.0))
    at_paper = np.all(mixed == np.float32(C.PAPER_START_POSE), axis=1)
    assert cfg.paper_start_prob == 0.25 and 420 < at_paper.sum() < 580  # binomial: 500 +- 19
    np.testing.assert_array_equal(mixed[~at_paper], ranged[~at_paper])  # its own stream: the rest unchanged
    assert not np.any(np.all(ranged == np.float32(C.PAPER_START_POSE), axis=1))


def test_drawn_mass_thrust_and_friction_are_the_simulated_ones(env):
    d = randomize.draw(ON, jax.random.PRNGKey(2), jnp.zeros(2), env.nominal_wheel_friction)
    d = d.replace(mass_scale=jnp.float32(1.15), thrust_scale=jnp.float32(0.93), wheel_friction=jnp.float32(0.55))
    ids = env.physics.ids
    model0 = jax.tree.map(np.asarray, env.physics.model)
    model = jax.tree.map(np.asarray, env.episode_physics(d).model)
    b = ids.drone_body
    np.testing.assert_allclose(model.body_mass[b], 1.15 * C.CF_MASS, rtol=1e-6)
    np.testing.assert_allclose(model.body_inertia[b], 1.15 * np.asarray(C.CF_INERTIA), rtol=1e-6)
    others = np.arange(model0.nbody) != b
    np.testing.assert_array_equal(model.body_mass[others], model0.body_mass[others])  # the UGV untouched
    np.testing.assert_allclose(model.actuator_gainprm[list(ids.rotor_actuators), 0], 0.93, rtol=1e-6)
    np.testing.assert_array_equal(model.actuator_gainprm[list(ids.wheel_actuators)],
                                  model0.actuator_gainprm[list(ids.wheel_actuators)])
    np.testing.assert_allclose(model.pair_friction[list(ids.wheel_pairs), :2], 0.55, rtol=1e-6)
    np.testing.assert_array_equal(model.pair_friction[list(ids.wheel_pairs), 2:],
                                  model0.pair_friction[list(ids.wheel_pairs), 2:])
    # The PID keeps its nominal model.
    assert env.episode_physics(d).pid_gains.mass == C.CF_MASS and env.episode_physics(d).pid_gains.kf == C.CF_KF


@ONE_BATCH
def test_heavier_or_weaker_drone_sags_as_its_simulated_mass_and_thrust_say(runs, env):
    """Rows 13-17 hold their start position on a parked UGV for 12 s. The PID commands
    kp e + ki I + m g for its nominal mass m; the rotors give thrust x that, the drone
    weighs mass x m g, so at rest e = (m g (mass / thrust - 1) - ki I) / kp."""
    on, hold, gains = runs["on"], runs["hold"], env.physics.pid_gains
    kp, ki, mg = gains.pos_p[2], gains.pos_i[2], C.CF_MASS * gains.gravity
    q = env.physics.ids.drone_qpos + 2
    error = {}
    for row, (mass, thrust) in SCALES.items():
        e = hold[row, 2] - on["qpos"][-5:, row, q].mean()  # set-point minus height
        predicted = (mg * (mass / thrust - 1.0) - ki * on["integral_z"][-5:, row].mean()) / kp
        assert abs(e - predicted) < 1.5e-3, (row, e, predicted)
        assert np.abs(on["qpos"][-5:, row, q] - on["qpos"][-1, row, q]).max() < 1e-3  # at rest
        error[(mass, thrust)] = e
    assert abs(error[(1.0, 1.0)]) < 1e-3
    assert error[(1.2, 1.0)] > 0.03 and error[(0.8, 1.0)] < -0.03  # heavier sags, lighter floats
    assert error[(1.0, 0.9)] > 0.01 and error[(1.0, 1.1)] < -0.01


@ONE_BATCH
def test_tyre_friction_changes_the_ugv_and_is_what_its_contacts_carry(runs, env):
    on = runs["on"]
    ugv = on["ugv"]  # (T, 22, 2) measured speed, yaw rate
    assert np.abs(ugv[:, 18] - ugv[:, 19]).max() > 0.02  # 0.5 against 1.0
    assert np.abs(ugv[:, 18] - ugv[:, 6]).max() > 0.01  # 0.5 against the model's 0.8
    data = runs["last"].pipeline_state
    contact = getattr(data, "_impl", data).contact
    geoms = np.asarray(contact.geom)  # (22, ncon, 2)
    m = scene.load_model()
    wheel_geoms = [int(m.pair_geom2[p]) for p in env.physics.ids.wheel_pairs]
    rows = np.isin(geoms[0, :, 1], wheel_geoms)
    assert set(geoms[0, rows, 1]) == set(wheel_geoms)  # the four tyres' contacts
    friction = np.asarray(contact.friction)[:, rows, :2]  # (22, contacts, 2)
    for row, value in ((18, 0.5), (19, 1.0), (6, env.nominal_wheel_friction)):
        np.testing.assert_allclose(friction[row], value, rtol=1e-6)


@ONE_BATCH
def test_delayed_actions_arrive_k_steps_late(runs):
    """With delay K, the policy's outputs move the drone exactly as the same outputs
    handed over K steps later with no delay (zero offsets, hold position, before)."""
    on = runs["on"]
    np.testing.assert_array_equal(on["qpos"][:, 9], on["qpos"][:, 10])  # K = 2
    np.testing.assert_array_equal(on["qpos"][:, 20], on["qpos"][:, 21])  # K = 1
    assert np.abs(on["qpos"][:, 9] - on["qpos"][:, 0]).max() > 1e-3  # and it is not the undelayed flight
    buffer = np.asarray(runs["last"].info["action_buffer"])  # (22, 3, 3): the newest row last
    np.testing.assert_array_equal(buffer[9], runs["plan"][-3:, 9].astype(np.float32))


@ONE_BATCH
def test_observation_noise_reaches_the_policy_only(runs):
    """Row 11 is row 0 with sigma 0.05 m / 0.2 m/s: physics, reward and termination equal,
    the observed relative position and velocity noisy by those sigmas, the task exact."""
    on = runs["on"]
    for name in ("qpos", "reward", "done", "true_obs"):
        np.testing.assert_array_equal(on[name][:, 11], on[name][:, 0], err_msg=name)
    np.testing.assert_allclose(on["true_obs"][:, 0], on["obs"][:, 0], atol=1e-6)  # row 0: sigma 0
    noise = on["obs"][:, 11] - on["true_obs"][:, 11]  # (T, 8)
    assert 0.04 < noise[:, :3].std() < 0.06 and abs(noise[:, :3].mean()) < 0.015
    assert 0.16 < noise[:, 3:6].std() < 0.24
    np.testing.assert_array_equal(noise[:, 6:], 0.0)
    assert len(np.unique(noise[:, 0])) == STEPS  # drawn anew every step


@ONE_BATCH
def test_a_command_change_switches_the_ugv_and_the_observation(runs):
    """Row 12 is row 4 (0.2 m/s straight) switching to (0.2, +pi/4) from policy step 8."""
    on = runs["on"]
    before = slice(0, 8)  # the observations after steps 1..8, i.e. policy steps 0..7
    np.testing.assert_array_equal(on["qpos"][before, 12], on["qpos"][before, 4])
    np.testing.assert_allclose(on["task"][before, 12], on["task"][before, 4])
    np.testing.assert_allclose(on["task"][8:, 12], np.float32([[0.2, math.pi / 4]] * (STEPS - 8)))
    np.testing.assert_allclose(on["obs"][8:, 12, 6:], on["task"][8:, 12])  # the policy is told
    np.testing.assert_array_equal(on["assigned"][:, 12], on["assigned"][:, 4])  # the episode's own task
    yaw = on["ugv"][-10:, :, 1].mean(0)
    assert abs(yaw[12] - math.pi / 4) < 0.1 and abs(yaw[4]) < 0.05
    assert abs(on["ugv"][-10:, 12, 0].mean() - 0.2) < 0.03


@ONE_BATCH
def test_a_nonfinite_randomised_state_ends_masked_and_counted(runs):
    states, step = runs["last"], runs["step"]
    broken = 14
    data = states.pipeline_state
    bad = states.replace(pipeline_state=data.replace(qvel=data.qvel.at[broken].set(jnp.nan)))
    actions = jnp.zeros((BATCH, 3))
    clean, hit = step(states, actions), step(bad, actions)
    assert hit.done[broken] == 1 and hit.metrics["nonfinite"][broken] == 1 and hit.reward[broken] == 0
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves((hit.obs, hit.reward, hit.metrics)))
    others = np.arange(BATCH) != broken
    np.testing.assert_array_equal(np.asarray(hit.obs)[others], np.asarray(clean.obs)[others])


# --- Training wrappers ---------------------------------------------------------------------
def test_auto_reset_redraws_the_domain_and_returns_to_the_assigned_task():
    cfg = EnvConfig(episode_length=3, mass_scale=(0.8, 1.2), action_delay=(0, 2),
                    command_change_prob=1.0, command_change_steps=(1, 1))
    env = LandingEnv(cfg)
    wrapped = wrappers.wrap_for_training(env, episode_length=3)
    n = 18
    s0 = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(wrapped.step)
    s1 = step(s0, jnp.ones((n, 3)))
    s2 = step(s1, jnp.ones((n, 3)))
    assigned = np.asarray(s0.info["assigned_task"])
    np.testing.assert_array_equal(np.asarray(s0.info["task"]), assigned)
    np.testing.assert_array_equal(np.asarray(s1.info["task"]), assigned)  # policy step 0: not yet
    changed = np.asarray(s2.info["task"])
    assert np.all(np.any(changed != assigned, axis=1))  # another of the 9 tasks, from step 1
    assert all(tuple(t) in {tuple(np.float32(x)) for x in C.TRAINING_TASKS} for t in changed)
    s3 = step(s2, jnp.ones((n, 3)))  # the episodes end here and start again
    np.testing.assert_array_equal(np.asarray(s3.info["task"]), assigned)  # balanced tasks kept
    m0, m3 = np.asarray(s0.info["domain"].mass_scale), np.asarray(s3.info["domain"].mass_scale)
    assert np.all(m0 != m3) and np.all((m3 >= 0.8) & (m3 <= 1.2))
    np.testing.assert_array_equal(np.asarray(s3.info["action_buffer"]), 0.0)  # a fresh delay line
    assert np.asarray(s3.info["policy_step"]).max() == 0


def test_task_box_draws_every_episodes_task_from_the_box():
    box = ((0.0, 0.4), (-1.0, 1.0))
    env = LandingEnv(EnvConfig(task_box=box))
    n = 180
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    s = jax.jit(wrappers.BalancedTaskVmap(env).reset)(keys)
    tasks = np.asarray(s.info["task"])
    for axis, (lo, hi) in enumerate(box):
        assert tasks[:, axis].min() >= lo and tasks[:, axis].max() <= hi
        assert tasks[:, axis].min() < lo + 0.05 * (hi - lo) and tasks[:, axis].max() > hi - 0.05 * (hi - lo)
    np.testing.assert_allclose(np.asarray(s.obs[:, 6:8]), tasks)
    # Auto-reset: a new draw per episode (the box), not the environment's first task.
    again = np.asarray(wrappers.episode_tasks(env, jax.random.split(jax.random.PRNGKey(1), n), s.info["task"]))
    assert np.all(np.any(again != tasks, axis=1)) and again.min(0)[0] >= 0.0 and again.max(0)[0] <= 0.4
    no_box = LandingEnv(EnvConfig())
    np.testing.assert_array_equal(np.asarray(wrappers.episode_tasks(no_box, keys, s.info["task"])), tasks)
    single = [np.asarray(env.reset(k).info["task"]) for k in keys[:8]]
    assert len({tuple(t) for t in single}) == 8  # Brax's reset draws from the box too


# --- Configuration ------------------------------------------------------------------------
def test_config_json_round_trips_the_ranges_and_old_files_still_load():
    robust = PRESETS["robust"]
    stored = json.loads(json.dumps(dataclasses.asdict(robust)))
    assert train_config_from_dict(stored) == robust
    old = json.loads(json.dumps(dataclasses.asdict(PRESETS["default"])))
    for name in ("action_delay", "obs_noise_pos", "obs_noise_vel", "mass_scale", "thrust_scale",
                 "wheel_friction", "task_box", "command_change_prob", "command_change_steps"):
        del old["env"][name]
    old["env"].update(start_radius=3.0, start_elevation=math.pi / 8, start_azimuth=math.pi / 2)
    assert train_config_from_dict(old) == PRESETS["default"]


def test_train_command_line_sets_the_ranges(tmp_path):
    cfg = train_cli.parse_train_args(["--preset", "robust", "--mass-scale", "0.9", "1.1", "--action-delay", "0", "1"])
    assert cfg.env.mass_scale == (0.9, 1.1) and cfg.env.action_delay == (0, 1)
    assert cfg.env.task_box == ((0.0, 0.4), (-1.0, 1.0))
    cfg = train_cli.parse_train_args(["--preset", "robust", "--task-box", "None", "--task-jitter", "0.05", "0.3"])
    assert cfg.env.task_box is None


# --- eval.py --suite ------------------------------------------------------------------------
SUITE_CONDITIONS = ["nominal", "wide-start", "delay-1", "delay-2", "noise-0.05", "mass-0.8", "mass-1.2",
                    "thrust-0.9", "thrust-1.1", "friction-0.5", "command-change", "ground-effect-1.5",
                    "drag-2", "motor-lag-0.02", "task-grid"]
SUMMARY_KEYS = {"success_mean_pct", "success_worst_pct", "collided_mean_pct", "collided_worst_pct",
                "out_of_bounds_mean_pct", "out_of_bounds_worst_pct", "timed_out_mean_pct",
                "timed_out_worst_pct", "nonfinite_mean_pct", "nonfinite_worst_pct", "worst_task"}


def test_suite_conditions_are_the_ends_of_the_robust_ranges():
    e = PRESETS["robust"].env
    by = {c.name: c.overrides for c in suite.CONDITIONS}
    assert list(by) == SUITE_CONDITIONS
    for name in ("robust", "robust-ci"):
        assert [c.name for c in suite.SUITES[name].conditions] == SUITE_CONDITIONS
    assert by["nominal"] == {} and by["task-grid"] == {}
    assert by["wide-start"] == {"start_radius": e.start_radius, "start_elevation": e.start_elevation,
                                "start_azimuth": e.start_azimuth}
    assert by["delay-1"] == {"action_delay": (1, 1)} and by["delay-2"] == {"action_delay": (e.action_delay[1],) * 2}
    assert by["noise-0.05"] == {"obs_noise_pos": (e.obs_noise_pos[1],) * 2, "obs_noise_vel": (e.obs_noise_vel[1],) * 2}
    assert by["mass-0.8"]["mass_scale"] == (e.mass_scale[0],) * 2 and by["mass-1.2"]["mass_scale"] == (e.mass_scale[1],) * 2
    assert by["thrust-0.9"]["thrust_scale"] == (e.thrust_scale[0],) * 2
    assert by["thrust-1.1"]["thrust_scale"] == (e.thrust_scale[1],) * 2
    assert by["friction-0.5"] == {"wheel_friction": (e.wheel_friction[0],) * 2}
    assert by["command-change"] == {"command_change_prob": 1.0, "task_box": e.task_box}
    assert by["ground-effect-1.5"] == {"ground_effect": True, "ground_effect_scale": (e.ground_effect_scale[1],) * 2}
    assert by["drag-2"] == {"rotor_drag": True, "drag_scale": (e.drag_scale[1],) * 2}
    assert by["motor-lag-0.02"] == {"motor_tau": pytest.approx(e.motor_tau * e.motor_tau_scale[1])}
    for s in suite.SUITES.values():  # the grids span the box
        speeds, turn_rates = inputs.parse_grid(s.grid)
        assert (speeds[0], speeds[-1]) == e.task_box[0] and (turn_rates[0], turn_rates[-1]) == e.task_box[1]
    ci = suite.SUITES["robust-ci"]
    assert ci.episodes >= 8 and len(inputs.parse_tasks(ci.tasks)) == 3


def _tiny_policy(path, env_config: EnvConfig):
    """A random 8 -> 8 -> 6 policy.npz that says it was trained in ``env_config``."""
    class Normaliser:
        mean, std = np.zeros(8), np.ones(8)

    rng = np.random.default_rng(0)
    layers = {f"hidden_{i}": {"kernel": rng.normal(size=(a, b)) * 0.3, "bias": np.zeros(b)}
              for i, (a, b) in enumerate([(8, 8), (8, 6)])}
    meta = {"activation": "tanh", "action_size": 3, "action_limit": 0.2,
            "env_config": json.loads(json.dumps(dataclasses.asdict(env_config)))}
    export.save_policy(path, Normaliser(), {"params": layers}, meta)


@pytest.fixture(scope="module")
def suite_run(tmp_path_factory):
    """eval.py --suite robust-ci on a random policy trained 'with' the robust preset's env:
    1 task, 1 episode, a 2 x 1 grid, 3 policy steps (the JSON's form, not its numbers)."""
    d = tmp_path_factory.mktemp("suite")
    _tiny_policy(d / "policy.npz", PRESETS["robust"].env)
    argv = ["--suite", "robust-ci", "--policy", str(d / "policy.npz"), "--episodes", "1",
            "--episode-length", "3", "--tasks", "0.2,0.5", "--grid", "0:0.2:2,0.5:0.5:1",
            "--json", str(d / "suite.json"), "--plots", str(d / "plots"), "--compile-cache", ""]
    stream = io.StringIO()
    returned = suite.run(parse.parse(EvalConfig, argv, "eval.py"), stream=stream)
    return {"dir": d, "stdout": stream.getvalue(), "json": json.loads((d / "suite.json").read_text()),
            "returned": returned}


def test_suite_prints_a_row_per_condition_and_writes_its_json_and_png(suite_run):
    data = suite_run["json"]
    assert data["suite"] == "robust-ci" and data["episodes_per_task"] == 1 and data["episode_length"] == 3
    assert data["tasks"] == [[0.2, 0.5]]
    assert [c["name"] for c in data["conditions"]] == SUITE_CONDITIONS
    assert data["conditions"] == json.loads(json.dumps(suite_run["returned"]))
    row_keys = {"task", "episodes", "success_pct", "collided_pct", "out_of_bounds_pct", "timed_out_pct",
                "nonfinite_pct", "time_to_land_s", "touchdown_offset_m", "ugv_speed_mps",
                "ugv_turn_rate_radps", "episode_reward", "episode_reward_terms"}  # eval.py's per-task rows
    for c in data["conditions"]:
        assert set(c["summary"]) == SUMMARY_KEYS, c["name"]
        assert all(set(r) == row_keys for r in c["tasks"]), c["name"]
        assert [r["task"] for r in c["tasks"]] == ([[0.0, 0.5], [0.2, 0.5]] if c["name"] == "task-grid"
                                                    else [[0.2, 0.5]])
        # 3 steps from 1.5 m or farther: no landing, nothing breaks; every episode is counted
        for r in c["tasks"]:
            total = r["success_pct"] + r["collided_pct"] + r["out_of_bounds_pct"] + r["timed_out_pct"]
            assert total == pytest.approx(100.0) and r["nonfinite_pct"] == 0.0
    by = {c["name"]: c for c in data["conditions"]}
    assert by["delay-2"]["overrides"] == {"action_delay": [2, 2]}
    assert by["task-grid"]["grid"] == {"speeds_mps": [0.0, 0.2], "turn_rates_radps": [0.5],
                                       "success_pct": [[0.0], [0.0]]}
    assert "grid" not in by["nominal"]
    lines = suite_run["stdout"].splitlines()
    for name in SUITE_CONDITIONS:
        assert sum(line.split()[:1] == [name] for line in lines) == 1, name
    png = suite_run["dir"] / "plots" / "robust-ci_suite.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_suite_conditions_differ_as_their_overrides_say(suite_run):
    """The nominal and command-change rows start alike and drive alike for 3 steps (the
    change comes at 1-8 s); the mass, delay, noise and air rows fly differently."""
    by = {c["name"]: c["tasks"][0] for c in suite_run["json"]["conditions"]}
    assert by["nominal"]["ugv_speed_mps"] == by["command-change"]["ugv_speed_mps"]
    for name in ("delay-2", "noise-0.05", "mass-1.2", "thrust-0.9", "ground-effect-1.5", "drag-2", "motor-lag-0.02"):
        assert by[name]["episode_reward"] != by["nominal"]["episode_reward"], name
    assert by["friction-0.5"]["ugv_speed_mps"] != by["nominal"]["ugv_speed_mps"]
