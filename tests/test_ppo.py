"""The PPO stages of ``mjx_landing.training.ppo`` on an environment without physics (toy_env): the
evaluation rides in the training batch, counts each episode once at the step it ends,
runs each row's quota of episodes back to back, ends as soon as its last episode does, and
a new one starts from a fresh snapshot with the same start keys (a confirming one judges the
same snapshot again, with start keys of its own)."""

import collections
import dataclasses
import re

import jax
import numpy as np
import pytest
from first_actions import first_actions
from toy_env import CountdownEnv, ToyConfig

from mjx_landing import runtime
from mjx_landing.task import wrappers
from mjx_landing.training import ppo
from mjx_landing.training.config import PPOConfig

LIMIT = 40  # policy steps: the episodes' time limit
EVAL_TASKS = ((0.1, 0.0), (0.2, 0.0), (0.4, 0.0))  # their episodes land at steps 1, 2 and 4
P = PPOConfig(num_envs=4, unroll_length=2, batch_size=4, num_minibatches=1, num_updates_per_batch=1,
              hidden_sizes=(8,))  # one unroll of 2 policy steps per training step


def make_programs(eval_episodes: int, p: PPOConfig = P):
    """6 evaluation rows, 2 of each of the 3 tasks, sharing ``eval_episodes`` a task."""
    wrap = lambda env: wrappers.wrap_for_training(env, LIMIT)
    return ppo.make_programs(wrap(CountdownEnv(ToyConfig(tasks=((0.3, 0.0),)))),
                             wrap(CountdownEnv(ToyConfig(tasks=EVAL_TASKS))), p,
                             num_envs=4, num_eval_envs=6, num_eval_tasks=3, eval_episodes=eval_episodes,
                             devices=1)


@pytest.fixture(scope="module")
def programs():
    return make_programs(eval_episodes=2)  # one episode a row


def stepped(programs, state, n, stop=False):
    reports = []
    for _ in range(n):
        state, report = programs.step(state, ppo.hyper(P), np.full((1,), stop))
        reports.append(jax.device_get(ppo.first_replica(report)))
    return state, reports


def test_an_evaluation_counts_each_episode_once_and_ends_with_its_last(programs):
    state = programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    state, (one, two, three) = stepped(programs, state, 3)
    assert one.evaluation_running == 2  # after policy steps 1-2: tasks 0 and 1 have landed
    assert list(one.evaluation["episodes"]) == [2, 2, 0]
    assert two.evaluation_running == 0  # after step 4, long before the 40-step limit
    for report in (two, three):  # ended episodes stay counted once, frozen
        np.testing.assert_array_equal(report.evaluation["episodes"], [2, 2, 2])
        np.testing.assert_array_equal(report.evaluation["landed"], [2, 2, 2])
        np.testing.assert_array_equal(report.evaluation["length"], [2, 4, 8])  # 2 episodes each
    assert int(ppo.first_replica(state.evaluation.policy_steps)) == 4
    # the 4 training environments (task 0.3) landed at policy steps 3 and 6: reported as they ended
    assert [r.episodes["episodes"] for r in (one, two, three)] == [0, 4, 4]
    assert [r.episodes["landed"] for r in (one, two, three)] == [0, 4, 4]

    snapshot = ppo.first_replica(state.evaluation.policy)
    same = lambda x, y: all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y), strict=True))
    # A confirming evaluation (draw > 0: a place in the streak) judges the snapshot once more.
    state = programs.begin_evaluation(state, np.int32(1))
    assert same(ppo.first_replica(state.evaluation.policy), snapshot)
    state = programs.begin_evaluation(state, np.int32(0))
    learner = ppo.first_replica(state.learner)
    fresh = ppo.first_replica(state.evaluation.policy)
    assert same(fresh, (learner.normalizer, learner.params.policy))  # the new snapshot is the learner of now
    assert not same(snapshot, fresh)
    _, (again,) = stepped(programs, state, 1)
    assert again.evaluation_running == 2 and list(again.evaluation["episodes"]) == [2, 2, 0]


def test_rows_run_their_quota_of_episodes_back_to_back():
    """3 episodes a task over 2 rows: the first row of each task runs 2, the second 1."""
    programs = make_programs(eval_episodes=3)
    state = programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    evaluation = ppo.first_replica(state.evaluation)
    np.testing.assert_array_equal(evaluation.task, [0, 1, 2, 0, 1, 2])
    np.testing.assert_array_equal(evaluation.quota, [2, 2, 2, 1, 1, 1])
    state, reports = stepped(programs, state, 4)  # policy steps 1-2, 3-4, 5-6, 7-8
    # task 0 ends an episode every policy step, task 1 every 2nd, task 2 every 4th
    assert [list(r.evaluation["episodes"]) for r in reports] == [[3, 2, 0], [3, 3, 2], [3, 3, 2], [3, 3, 3]]
    assert [list(r.evaluation_remaining) for r in reports] == [[0, 1, 3], [0, 0, 1], [0, 0, 1], [0, 0, 0]]
    assert [int(r.evaluation_running) for r in reports] == [3, 1, 1, 0]
    np.testing.assert_array_equal(reports[-1].evaluation["landed"], [3, 3, 3])
    np.testing.assert_array_equal(reports[-1].evaluation["length"], [3, 6, 12])  # 3 episodes each

    # The next evaluation starts its rows where the first did: the same keys, the same starts.
    first = ppo.first_replica(programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1)).env.obs)
    assert not np.array_equal(ppo.first_replica(state.env.obs)[4:], first[4:])
    state = programs.begin_evaluation(state, np.int32(0))
    np.testing.assert_array_equal(ppo.first_replica(state.env.obs)[4:], first[4:])
    # A confirming evaluation (stop_rule.streak) draws start poses of its own, each place in
    # the streak others, on the same tasks and quotas; the base key stays for the next one.
    starts, base = {}, ppo.first_replica(state.evaluation.key)
    for draw in (1, 2, 0):
        state = programs.begin_evaluation(state, np.int32(draw))
        starts[draw] = ppo.first_replica(state.env.obs)[4:]
        evaluation = ppo.first_replica(state.evaluation)
        np.testing.assert_array_equal(evaluation.quota, [2, 2, 2, 1, 1, 1])
        np.testing.assert_array_equal(evaluation.key, base)
    assert not np.allclose(starts[1][:, :6], first[4:, :6]) and not np.allclose(starts[2][:, :6], starts[1][:, :6])
    np.testing.assert_array_equal(starts[1][:, 6:], first[4:, 6:])  # the same tasks
    np.testing.assert_array_equal(starts[0], first[4:])


def test_a_stop_request_of_any_device_reaches_every_report(programs):
    state = programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    state, (quiet,) = stepped(programs, state, 1)
    _, (asked,) = stepped(programs, state, 1, stop=True)
    assert not quiet.stop and asked.stop


def test_the_learning_rate_schedule_runs_linearly_to_its_final_value_and_reaches_the_step(programs):
    """``--learning-rate-final``: the rate is a function of the step (so a resume continues
    it), linear from ``learning_rate`` to the final value at ``num_timesteps``; the step
    applies it: at a final rate of 0, the last step leaves the policy as it was."""
    sched = dataclasses.replace(P, num_timesteps=1000, learning_rate=1e-3, learning_rate_final=0.0)
    assert [ppo.learning_rate(sched, s) for s in (0, 250, 1000, 5000)] == pytest.approx([1e-3, 7.5e-4, 0.0, 0.0])
    assert ppo.learning_rate(P, 10**9) == P.learning_rate  # None: constant
    fresh = lambda: programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    params = lambda s: jax.tree.leaves(jax.device_get(s.learner.params.policy))
    before = params(fresh())
    moved, _ = programs.step(fresh(), ppo.hyper(sched, 0), np.full((1,), False))  # the step donates its state
    still, _ = programs.step(fresh(), ppo.hyper(sched, 1000), np.full((1,), False))
    assert any(not np.array_equal(a, b) for a, b in zip(params(moved), before, strict=True))
    for a, b in zip(params(still), before, strict=True):
        np.testing.assert_array_equal(a, b)


def test_an_initial_action_std_and_mean_start_every_seed_from_the_same_actions():
    """Brax's draw gives each seed its own first actions (a std that varies several-fold from
    state to state, a mean offset); ``initial_action_std`` starts every seed, in every state,
    at mean ~0 and that std, ``initial_action_mean`` at those offsets; None keeps Brax's draw
    exactly, and the init stage applies both."""
    p = dataclasses.replace(P, hidden_sizes=(32, 32))
    nets = ppo.make_networks(8, 3, p)
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(7), (512, 8))  # (N, O)
    brax_means = []
    for seed in range(4):
        key = jax.random.PRNGKey(seed)
        drawn = nets.policy_network.init(key)
        assert jax.tree.all(jax.tree.map(np.array_equal, ppo.init_policy(nets, key, None), drawn))
        loc, std = first_actions(nets, drawn, obs)
        assert std.max() / std.min() > 3.0
        brax_means.append(std.mean())
        loc, std = first_actions(nets, ppo.init_policy(nets, key, 0.7), obs)
        np.testing.assert_allclose(std, 0.7, atol=0.05)
        assert np.abs(loc).max() < 0.15
    assert max(brax_means) - min(brax_means) > 0.05
    for seed in range(4):  # a mean alone: those offsets, and the std of Brax's zero bias
        loc, std = first_actions(nets, ppo.init_policy(nets, jax.random.PRNGKey(seed), None, (0.3, 0.0, -0.5)), obs)
        np.testing.assert_allclose(np.tanh(loc).mean(axis=0), [0.3, 0.0, -0.5], atol=0.03)
        assert np.abs(np.tanh(loc) - [0.3, 0.0, -0.5]).max() < 0.15
        np.testing.assert_allclose(std, np.log(2.0) + 1e-3, atol=0.05)

    for mean in (None, (0.0, 0.0, -0.5)):
        started = make_programs(eval_episodes=2, p=dataclasses.replace(P, initial_action_std=0.7,
                                                                       initial_action_mean=mean))
        state = started.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
        last = jax.device_get(ppo.first_replica(state.learner.params.policy))["params"]["hidden_1"]
        assert last["bias"].shape == (6,)  # loc, then std, of 3 actions
        np.testing.assert_allclose(np.tanh(last["bias"][:3]), mean or (0.0, 0.0, 0.0), atol=1e-6)
        np.testing.assert_allclose(np.log1p(np.exp(last["bias"][3:])), 0.7, rtol=1e-5)


def test_the_stages_compile_once_with_the_projects_xla_options():
    programs = make_programs(eval_episodes=2)
    state = programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    state, _ = stepped(programs, state, 1)
    executable = programs.step.executable  # built by the first call, kept for the next
    state, _ = stepped(programs, state, 1)
    assert programs.step.executable is executable
    other = jax.tree.map(lambda x: x[:, :-1] if x.ndim > 1 else x, state)  # a row short
    with pytest.raises(TypeError, match="differ from the types for which this computation was compiled"):
        programs.step(other, ppo.hyper(P), np.full((1,), False))  # refused, not compiled again
    # runtime.COMPILER_OPTIONS are options XLA knows (a name or value it does not raises here)
    jax.jit(lambda x: x + 1, compiler_options=runtime.COMPILER_OPTIONS).lower(1.0).compile()
    with pytest.raises(Exception, match="No such compile option"):
        jax.jit(lambda x: x + 1, compiler_options={"xla_no_such_option": "1"}).lower(1.0).compile()


def _dot_precisions(p: PPOConfig) -> collections.Counter:
    """The precisions of the training step's matmuls, traced as the loop traces it."""
    programs = make_programs(eval_episodes=2, p=p)
    state = programs.init(jax.random.split(jax.random.PRNGKey(0), 1), jax.random.PRNGKey(1))
    with jax.default_matmul_precision("highest"):
        text = programs.step.fn.lower(state, ppo.hyper(p), np.full((1,), False)).as_text()
    return collections.Counter(re.findall(r"dot_general .*precision = \[(\w+), \w+\]", text))


def test_only_the_sgd_runs_at_its_matmul_precision():
    highest, tf32 = (_dot_precisions(dataclasses.replace(P, sgd_precision=s)) for s in ("highest", "tensorfloat32"))
    assert set(highest) == {"HIGHEST"}
    assert tf32["HIGH"] > 0 and tf32["HIGHEST"] > 0  # the SGD's passes moved; acting and the evaluation did not
    assert tf32["HIGH"] + tf32["HIGHEST"] == highest["HIGHEST"]
