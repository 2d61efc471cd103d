"""The landing environment: compilation, observation, reward, episode semantics, tasks."""


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_landing import constants as C
from mjx_landing.sim import scene
from mjx_landing.task import rewards, wrappers
from mjx_landing.task.config import EnvConfig
from mjx_landing.task.env import LandingEnv

BATCH = 9  # one compiled shape for every batched test below


@pytest.fixture(scope="module")
def env():
    return LandingEnv(EnvConfig())


@pytest.fixture(scope="module")
def vstep(env):
    return jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="module")
def vreset(env):
    return jax.jit(jax.vmap(env.reset_with_task))


def _heights():
    """Top-surface heights of the landing areas and the foot drop of the drone, from the model."""
    m = mujoco.MjModel.from_xml_path(str(scene.model_path(scene.SCENE)))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    top = lambda name: d.geom(name).xpos[2] + m.geom(name).size[2]
    foot = m.geom("drone_foot0")
    foot_drop = -foot.pos[2] + foot.size[0]
    chassis_front = d.geom(C.CHASSIS_GEOM).xpos[0] + m.geom(C.CHASSIS_GEOM).size[0]
    return top(C.INNER_AREA_GEOM), top(C.OUTER_AREA_GEOM), foot_drop, chassis_front


def _place(env, states, positions):
    """Moves each environment's drone to ``positions`` (B, 3) at rest."""
    q = env.physics.ids.drone_qpos
    data = states.pipeline_state
    data = data.replace(qpos=data.qpos.at[:, q : q + 3].set(positions))
    obs = jax.vmap(env._observation)(data, states.info["task"])
    return states.replace(pipeline_state=data, obs=obs)


def test_reset_and_step_compile_and_stay_finite_for_400_random_steps(env, vstep, vreset):
    tasks = jnp.asarray(C.TRAINING_TASKS, dtype=jnp.float32)
    states = vreset(jax.random.split(jax.random.PRNGKey(0), BATCH), tasks)
    assert states.obs.shape == (BATCH, 8) == (BATCH, env.observation_size)
    np.testing.assert_allclose(states.obs[:, 6:], tasks)
    # Unbatched jit too.
    single = jax.jit(env.step)(jax.tree.map(lambda x: x[0], states), jnp.zeros(3))
    assert single.obs.shape == (8,)

    def body(s, key):
        a = jax.random.uniform(key, (BATCH, 3), minval=-1.0, maxval=1.0)
        s = jax.vmap(env.step)(s, a)
        return s, (jnp.all(jnp.isfinite(s.obs)), jnp.all(jnp.isfinite(s.reward)), s.metrics["nonfinite"])

    _, (obs_ok, rew_ok, nonfinite) = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 400)))(
        states, jax.random.PRNGKey(1)
    )
    assert bool(jnp.all(obs_ok)) and bool(jnp.all(rew_ok))
    assert float(nonfinite.sum()) == 0.0


def test_reward_terms_match_hand_computation():
    x = jnp.array([0.5, -2.0, 0.1, -0.3, 1.5, 0.0])
    phi_prev = -0.02
    k, r_dock, gamma = 0.001, 30.0, 0.9
    field = -k * (0.5 + 4.0 + 0.1 + 0.3 + 2.25 + 0.0)
    for landed in (0.0, 1.0):
        terms, phi = rewards.reward_terms(x, landed, phi_prev, k, r_dock, gamma)
        phi_hand = field + r_dock * landed
        assert float(phi) == pytest.approx(phi_hand, rel=1e-6)
        assert float(terms["field"]) == pytest.approx(field, rel=1e-6)
        assert float(terms["dock"]) == pytest.approx(r_dock * landed)
        total = sum(float(v) for v in terms.values())
        assert total == pytest.approx(phi_hand + gamma * phi_hand - phi_prev, rel=1e-6)


def test_shaping_k_scales_only_the_shaping_potential():
    x = jnp.array([0.5, -2.0, 0.1, -0.3, 1.5, 0.0])
    cost = 0.5 + 4.0 + 0.1 + 0.3 + 2.25 + 0.0
    k, k_s, r_dock, gamma, phi_prev = 0.001, 0.05, 30.0, 0.97, -0.4
    for landed in (0.0, 1.0):
        terms, phi = rewards.reward_terms(x, landed, phi_prev, k, r_dock, gamma, shaping_k=k_s)
        assert float(phi) == pytest.approx(-k_s * cost + r_dock * landed, rel=1e-6)
        assert float(terms["field"]) == pytest.approx(-k * cost, rel=1e-6)  # the paper's r_t part
        assert float(terms["dock"]) == pytest.approx(r_dock * landed)
        assert float(terms["shaping"]) == pytest.approx(gamma * float(phi) - phi_prev, rel=1e-6)
    # Telescoping: over a path the shaping sums to gamma-discounted Phi(end) - Phi(start)
    # whatever the steps between, i.e. it is potential-based.
    path = [jnp.array([3.0 - 0.5 * i, 0.2, 1.0 - 0.1 * i, 0.1, 0.0, 0.0]) for i in range(6)]
    _, phi = rewards.reward_terms(path[0], 0.0, 0.0, k, r_dock, 1.0, shaping_k=k_s)
    start, total = float(phi), 0.0
    for x in path[1:]:
        terms, phi = rewards.reward_terms(x, 0.0, phi, k, r_dock, 1.0, shaping_k=k_s)
        total += float(terms["shaping"])
    assert total == pytest.approx(float(phi) - start, rel=1e-5)
    assert total > 0.0  # closing in pays


def test_env_reward_is_eq3_of_its_own_observation(env, vstep, vreset):
    tasks = jnp.asarray(C.TRAINING_TASKS, dtype=jnp.float32)
    s0 = vreset(jax.random.split(jax.random.PRNGKey(3), BATCH), tasks)
    s1 = vstep(s0, jnp.zeros((BATCH, 3)))
    obs = np.asarray(s1.obs[:, :6], dtype=np.float64)
    f = np.where(np.abs(obs) < 1, np.abs(obs), obs**2)
    phi1 = -0.001 * f.sum(1)
    obs0 = np.asarray(s0.obs[:, :6], dtype=np.float64)
    phi0 = -0.001 * np.where(np.abs(obs0) < 1, np.abs(obs0), obs0**2).sum(1)
    gamma = env.config.shaping_discount
    np.testing.assert_allclose(s1.reward, phi1 + gamma * phi1 - phi0, rtol=1e-4, atol=1e-7)
    assert float(s1.metrics["landed"].sum()) == 0.0


@pytest.fixture(scope="module")
def scenarios(env, vstep, vreset):
    """Nine start states on a parked UGV (task 0, 0), two policy steps pressing down."""
    inner, outer, foot_drop, front = _heights()
    eps = 5e-4
    positions = np.array([
        [0.0, 0.0, inner + foot_drop - eps],  # 0: on the inner area
        [0.05, -0.05, inner + foot_drop - eps],  # 1: on the inner area, off centre
        [0.23, 0.23, outer + foot_drop - eps],  # 2: on the outer area only
        [2.0, 2.0, foot_drop - eps],  # 3: on the floor
        [front + 0.028 + 0.01 - 0.002, 0.0, 0.28],  # 4: against the chassis' front face
        [0.0, 5.6, 1.0],  # 5: beyond the 5 m boundary
        [0.0, 2.5, 1.5],  # 6: hovering in free air
        [0.0, -2.5, 1.5],  # 7: hovering in free air
        [0.0, 0.0, 1.2],  # 8: above the pad
    ])
    tasks = jnp.zeros((BATCH, 2))
    s = vreset(jax.random.split(jax.random.PRNGKey(5), BATCH), tasks)
    s = _place(env, s, jnp.asarray(positions, dtype=jnp.float32))
    down = jnp.tile(jnp.array([0.0, 0.0, -1.0]), (BATCH, 1))
    hover = jnp.zeros((BATCH, 3))
    action = jnp.where(jnp.arange(BATCH)[:, None] < 5, down, hover)
    s1 = vstep(s, action)
    s2 = vstep(s1, action)
    return jax.tree.map(np.asarray, (s1, s2))


def test_touching_inner_area_for_two_policy_steps_lands_and_not_after_one(scenarios):
    s1, s2 = scenarios
    for i in (0, 1):
        assert s1.metrics["landed"][i] == 0 and s1.done[i] == 0, "landed after one policy step"
        assert s2.metrics["landed"][i] == 1 and s2.done[i] == 1
        assert s2.metrics["collided"][i] == 0
        assert s2.reward[i] > 30.0  # R_dock arrived
        assert s2.metrics["touchdown_offset"][i] < 0.1


def test_outer_area_only_is_a_collision(scenarios):
    s1, _ = scenarios
    assert s1.metrics["collided"][2] == 1 and s1.done[2] == 1 and s1.metrics["landed"][2] == 0


def test_floor_is_a_collision(scenarios):
    s1, _ = scenarios
    assert s1.metrics["collided"][3] == 1 and s1.done[3] == 1


def test_chassis_is_a_collision(scenarios):
    s1, _ = scenarios
    assert s1.metrics["collided"][4] == 1 and s1.done[4] == 1


def test_beyond_boundary_is_out_of_bounds(scenarios):
    s1, _ = scenarios
    assert s1.metrics["out_of_bounds"][5] == 1 and s1.done[5] == 1
    assert s1.metrics["collided"][5] == 0


def test_free_flight_does_not_end(scenarios):
    s1, s2 = scenarios
    for i in (6, 7, 8):
        assert s2.done[i] == 0
        assert all(s2.metrics[k][i] == 0 for k in ("landed", "collided", "out_of_bounds", "nonfinite"))


def test_time_limit_is_a_truncation_not_a_termination():
    env = LandingEnv(EnvConfig(episode_length=400, tasks=((0.0, 0.0),)))  # a parked UGV
    wrapped = wrappers.wrap_for_training(env, episode_length=400)
    s = wrapped.reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    hold = jnp.zeros((BATCH, 3))

    def body(s, _):
        s = wrapped.step(s, hold)
        return s, (s.done, s.info["truncation"], s.metrics["timed_out"], s.metrics["collided"],
                   s.metrics["landed"], s.metrics["out_of_bounds"])

    _, (done, trunc, timed_out, collided, landed, oob) = jax.jit(
        lambda s: jax.lax.scan(body, s, None, length=401)
    )(s)
    done, trunc = np.asarray(done), np.asarray(trunc)
    assert done[:399].sum() == 0, "a hovering drone ended its episode early"
    assert np.all(done[399] == 1) and np.all(trunc[399] == 1)
    assert np.all(np.asarray(timed_out)[399] == 1)
    assert np.asarray(collided).sum() == np.asarray(landed).sum() == np.asarray(oob).sum() == 0
    assert np.all(done[400] == 0), "the auto-reset did not start a new episode"


def test_staggered_starts_spread_the_first_time_limits_and_then_keep_the_full_one():
    limit, n = 8, 64
    env = LandingEnv(EnvConfig(episode_length=limit, tasks=((0.0, 0.0),)))  # a parked UGV
    wrapped = wrappers.wrap_for_training(env, episode_length=limit, staggered=True)
    s = wrapped.reset(jax.random.split(jax.random.PRNGKey(0), n))
    start = np.asarray(s.info["steps"]).astype(int)  # (n,)
    assert start.min() >= 0 and start.max() < limit and len(np.unique(start)) >= limit // 2
    np.testing.assert_array_equal(np.asarray(s.info["policy_step"]), 0)  # the env's own clock starts at 0

    def body(s, _):
        s = wrapped.step(s, jnp.zeros((n, 3)))  # hover: only the time limit ends an episode
        return s, (s.done, s.info["truncation"])

    _, (done, trunc) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=2 * limit))(s)
    done, trunc = np.asarray(done), np.asarray(trunc)  # (2 * limit, n)
    first = done.argmax(axis=0) + 1  # the policy step that ended each first episode
    np.testing.assert_array_equal(first, limit - start)
    np.testing.assert_array_equal(trunc[first - 1, np.arange(n)], 1)
    again = (done * np.arange(1, 2 * limit + 1)[:, None]).max(axis=0)  # the last ending
    np.testing.assert_array_equal(again, first + limit)  # the next episode lasts the whole limit


@pytest.mark.parametrize("n", [2048, 100])
def test_balanced_task_assignment(n):
    counts = np.bincount(np.asarray(wrappers.balanced_task_indices(n, 9)), minlength=9)
    assert counts.sum() == n
    assert counts.min() == n // 9 and counts.max() == -(-n // 9)


def test_balanced_reset_for_2048_envs():
    env = LandingEnv(EnvConfig())
    s = jax.jit(wrappers.BalancedTaskVmap(env).reset)(jax.random.split(jax.random.PRNGKey(0), 2048))
    tasks = np.asarray(s.info["task"])
    _, counts = np.unique(tasks, axis=0, return_counts=True)
    assert len(counts) == 9 and counts.min() == 2048 // 9 and counts.max() == -(-2048 // 9)


def test_tasks_are_kept_and_start_poses_redrawn_across_auto_resets():
    env = LandingEnv(EnvConfig(episode_length=3))
    wrapped = wrappers.wrap_for_training(env, episode_length=3)
    n = 100
    s0 = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(wrapped.step)
    s = s0
    for _ in range(4):  # episodes end at step 3; step 4 runs in the new episode
        s = step(s, jnp.zeros((n, 3)))
    np.testing.assert_array_equal(np.asarray(s.info["task"]), np.asarray(s0.info["task"]))
    counts = np.unique(np.asarray(s.info["task"]), axis=0, return_counts=True)[1]
    assert counts.min() == n // 9 and counts.max() == -(-n // 9)
    # New start poses: the drone positions after one step of the new episodes differ from
    # those after one step of the first episodes.
    s1 = step(s0, jnp.zeros((n, 3)))
    q = env.physics.ids.drone_qpos
    first = np.asarray(s1.pipeline_state.qpos[:, q : q + 3])
    again = np.asarray(s.pipeline_state.qpos[:, q : q + 3])
    assert np.all(np.abs(first - again).max(axis=1) > 1e-3)
    assert np.asarray(s.info["policy_step"]).max() == 1


def test_task_jitter_perturbs_each_environment_once_and_keeps_it_across_resets():
    jitter = (0.05, 0.3)
    env = LandingEnv(EnvConfig(episode_length=3, task_jitter=jitter))
    wrapped = wrappers.wrap_for_training(env, episode_length=3)
    n = 180
    s0 = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    tasks = np.asarray(s0.info["task"])  # (n, 2)
    nominal = np.asarray(env.task(wrappers.balanced_task_indices(n, env.num_tasks)))
    dev = tasks - nominal
    assert np.all(np.abs(dev) <= np.asarray(jitter) + 1e-6)
    # Spread over the whole box, not one shared draw: both signs, near both edges.
    for axis, half in enumerate(jitter):
        assert dev[:, axis].min() < -0.8 * half and dev[:, axis].max() > 0.8 * half
    assert len(np.unique(tasks, axis=0)) == n
    np.testing.assert_allclose(np.asarray(s0.obs[:, 6:8]), tasks)  # the policy observes it
    step = jax.jit(wrapped.step)
    s = s0
    for _ in range(4):  # through one auto-reset
        s = step(s, jnp.zeros((n, 3)))
    np.testing.assert_array_equal(np.asarray(s.info["task"]), tasks)


def test_no_task_jitter_gives_the_exact_tasks():
    env = LandingEnv(EnvConfig(task_jitter=(0.0, 0.0)))
    s = jax.jit(wrappers.BalancedTaskVmap(env).reset)(jax.random.split(jax.random.PRNGKey(0), 18))
    nominal = np.asarray(env.task(wrappers.balanced_task_indices(18, env.num_tasks)))
    np.testing.assert_array_equal(np.asarray(s.info["task"]), nominal)
