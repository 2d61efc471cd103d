"""PPO composed from Brax's parts, one training step at a time, with the evaluation beside it.

Brax's networks (``ppo.networks``), loss (``ppo.losses.compute_ppo_loss``), gradient
(``training.gradients.loss_and_pgrad``) and running observation statistics do the maths;
this module arranges them in the stages that ``brax.training.agents.ppo.train`` keeps
inside one call, so that the trainer can stop, checkpoint and resume between any two
training steps::

    minibatch_step -> sgd_step -> training_step (unroll, normaliser, SGD)

Evaluation runs inside the training step: the evaluation's environments ride in the same
batch as the training environments (the physics compiles once, in one program) and are
driven by the deterministic policy of the snapshot taken when the evaluation began. Each
evaluation environment (a row) runs a quota of episodes of one task back to back, fixed
before the evaluation starts, so a few rows (under 3 % of the default batch) run all the
episodes and short episodes are not favoured; a row stops counting once its quota has
ended. Every evaluation starts from the same keys: successive snapshots meet the same
start poses and draws. The step reports each task's landings and episodes still to end,
from which the host (``stop_rule``) decides when the evaluation is over;
``begin_evaluation`` then takes the next snapshot. A confirming evaluation
(``stop_rule.streak``) judges the snapshot that just passed once more, on start poses
drawn from that key folded with its place in the streak: the policy a run stops with has
passed each of its C evaluations on episodes of their own.

``LoopState`` holds everything a run needs to continue exactly: parameters, Adam state,
observation normaliser, every environment's state, the evaluation in flight and the PRNG
key. Outside ``pmap`` each of its leaves has a leading device axis.
"""

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import gradients, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from flax import struct

from mjx_landing import runtime
from mjx_landing.policy.jax_policy import ACTIVATIONS
from mjx_landing.task import wrappers
from mjx_landing.training.config import PPOConfig

AXIS = wrappers.PMAP_AXIS  # the device axis: gradients and statistics are averaged over it


@struct.dataclass
class Hyper:
    """Hyper-parameters fed to the compiled step as inputs rather than baked into it as
    constants: runs that differ only in these (a sweep, a resumed run) share one program."""

    learning_rate: jax.Array  # ()
    entropy_cost: jax.Array  # ()
    clipping_epsilon: jax.Array  # ()
    reward_scaling: jax.Array  # ()


def learning_rate(p: PPOConfig, step: int) -> float:
    """``p.learning_rate``, or its linear way to ``p.learning_rate_final`` at ``step``."""
    if p.learning_rate_final is None:
        return p.learning_rate
    done = min(step / p.num_timesteps, 1.0)
    return p.learning_rate + (p.learning_rate_final - p.learning_rate) * done


def hyper(p: PPOConfig, step: int = 0) -> Hyper:
    """The hyper-parameters of the training step that begins at env step ``step``."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return Hyper(f32(learning_rate(p, step)), f32(p.entropy_cost), f32(p.clipping_epsilon),
                 f32(p.reward_scaling))


@struct.dataclass
class Learner:
    params: ppo_losses.PPONetworkParams
    optimizer_state: optax.OptState
    normalizer: running_statistics.RunningStatisticsState


@struct.dataclass
class Evaluation:
    """The deterministic evaluation in flight on this device."""

    policy: tuple  # (normaliser, policy parameters): the snapshot being evaluated
    key: jax.Array  # (2,) uint32: every evaluation's episodes start from this key
    task: jax.Array  # (E,) int32, index into the evaluation tasks
    quota: jax.Array  # (E,) int32, episodes the row runs back to back
    ended: jax.Array  # (E,) int32, of those, the ones that have ended
    totals: dict  # name -> (K,) sums over this device's ended episodes, per task
    policy_steps: jax.Array  # () int32, policy steps since it began

    @property
    def active(self) -> jax.Array:
        """(E,) bool: the row still has an episode running."""
        return self.ended < self.quota


@struct.dataclass
class LoopState:
    learner: Learner
    env: object  # brax State of N training + E evaluation environments (rows N: are evaluation)
    evaluation: Evaluation
    key: jax.Array  # (2,) uint32


@struct.dataclass
class StepReport:
    """What the host reads after a training step; summed over every device (and host)."""

    episodes: dict  # name -> () sums over the training episodes that ended in this step
    evaluation: dict  # name -> (K,) sums over the evaluation's ended episodes so far
    evaluation_remaining: jax.Array  # (K,) the evaluation's episodes still to end, per task
    evaluation_running: jax.Array  # () evaluation rows still running an episode
    losses: dict  # name -> () loss terms, averaged over the SGD passes
    stop: jax.Array  # () True if any process asked to stop


class Programs(NamedTuple):
    """The compiled stages (``pmap``ped over the local devices) and the networks."""

    init: Callable  # (local keys (D, 2), global key (2,)) -> LoopState
    step: runtime.CompiledOnce  # (LoopState, Hyper, stop requests (D,) bool) -> (LoopState, StepReport)
    begin_evaluation: runtime.CompiledOnce  # (LoopState, draw () int32: 0 the usual episodes) -> LoopState
    networks: ppo_networks.PPONetworks


def make_networks(observation_size: int, action_size: int, p: PPOConfig) -> ppo_networks.PPONetworks:
    preprocess = running_statistics.normalize if p.normalize_observations else types.identity_observation_preprocessor
    return ppo_networks.make_ppo_networks(
        observation_size, action_size, preprocess_observations_fn=preprocess,
        policy_hidden_layer_sizes=p.hidden_sizes, value_hidden_layer_sizes=p.hidden_sizes,
        activation=ACTIVATIONS[p.activation],
    )


LAST_LAYER_SCALE = 0.01
"""Factor on the policy's last-layer weights under ``initial_action_std`` or
``initial_action_mean``: small, so that the state barely moves the first actions (the start
Andrychowicz et al. 2021, "What matters in on-policy reinforcement learning?", recommend)."""


def init_policy(nets: ppo_networks.PPONetworks, key, initial_action_std: float | None,
                initial_action_mean: tuple[float, ...] | None = None):
    """The policy's first parameters: Brax's draw, or (either option set) that draw with the
    last layer's weights scaled by ``LAST_LAYER_SCALE``, the bias of its loc half at
    atanh of the mean (0 when unset) and that of its std half at softplus^-1 of the std
    (Brax's zero bias, a std of 0.69, when unset; Brax's tanh-normal adds a floor of 0.001)."""
    params = nets.policy_network.init(key)
    if initial_action_std is None and initial_action_mean is None:
        return params
    layers = params["params"]
    last = max(layers, key=lambda name: int(name.rsplit("_", 1)[1]))  # Brax's MLP: hidden_0 ... hidden_L
    kernel, bias = layers[last]["kernel"], layers[last]["bias"]  # (H, 2A), (2A,): loc, then std
    half = bias.shape[-1] // 2
    loc = jnp.zeros(half) if initial_action_mean is None else jnp.arctanh(jnp.asarray(initial_action_mean, jnp.float32))
    bias = bias.at[:half].set(loc)
    if initial_action_std is not None:
        bias = bias.at[half:].set(jnp.log(jnp.expm1(jnp.float32(initial_action_std))))
    last_layer = {"kernel": kernel * LAST_LAYER_SCALE, "bias": bias}
    return {**params, "params": {**layers, last: last_layer}}


def _rows(tree, start: int, stop: int | None = None):
    return jax.tree.map(lambda x: x[start:stop], tree)


def _put_rows(tree, start: int, rows):
    return jax.tree.map(lambda x, r: x.at[start:].set(r), tree, rows)


def eval_quota(row, num_tasks: int, rows_per_task: int, episodes: int):
    """Episodes that evaluation row ``row`` (global index; its task is ``row mod
    num_tasks``) runs: ``episodes`` per task shared over its ``rows_per_task`` rows, the
    first ones taking one more where they do not divide."""
    rank = row // num_tasks  # the row's place among its task's rows
    return episodes // rows_per_task + (rank < episodes % rows_per_task)


def make_programs(env, eval_env, p: PPOConfig, *, num_envs: int, num_eval_envs: int,
                  num_eval_tasks: int, eval_episodes: int, devices: int) -> Programs:
    """The stages for ``env`` (wrapped for training: batched, episodic, auto-resetting) and
    ``eval_env`` (wrapped the same way, its reset giving the evaluation's tasks).

    ``num_envs`` and ``num_eval_envs`` (the evaluation's rows) are totals over all devices
    of all processes, ``devices`` that device count; ``eval_episodes`` the episodes of
    each evaluation task, shared over its num_eval_envs / num_eval_tasks rows.
    """
    stages = _Stages(env, eval_env, p, num_envs=num_envs, num_eval_envs=num_eval_envs,
                     num_eval_tasks=num_eval_tasks, eval_episodes=eval_episodes, devices=devices)
    return Programs(
        init=jax.pmap(stages.init, axis_name=AXIS, in_axes=(0, None)),
        step=runtime.CompiledOnce(
            jax.pmap(stages.training_step, axis_name=AXIS, in_axes=(0, None, 0), donate_argnums=0)),
        begin_evaluation=runtime.CompiledOnce(
            jax.pmap(stages.begin_evaluation, axis_name=AXIS, in_axes=(0, None), donate_argnums=0)),
        networks=stages.nets,
    )


class _Stages:
    """The per-device functions ``make_programs`` compiles, and the sizes they share."""

    def __init__(self, env, eval_env, p: PPOConfig, *, num_envs: int, num_eval_envs: int,
                 num_eval_tasks: int, eval_episodes: int, devices: int):
        self.env, self.eval_env, self.p = env, eval_env, p
        self.n = num_envs // devices  # training environments per device
        self.e = num_eval_envs // devices  # evaluation environments per device
        self.num_eval_tasks, self.eval_episodes = num_eval_tasks, eval_episodes
        self.rows_per_task = num_eval_envs // num_eval_tasks
        self.unrolls = p.batch_size * p.num_minibatches // num_envs  # unrolls of every env per update
        self.nets = make_networks(env.observation_size, env.action_size, p)
        self.make_policy = ppo_networks.make_inference_fn(self.nets)
        self.optimizer = optax.scale_by_adam()
        if p.max_grad_norm is not None:
            self.optimizer = optax.chain(optax.clip_by_global_norm(p.max_grad_norm), self.optimizer)

    # --- The evaluation ------------------------------------------------------------------
    def new_evaluation(self, policy, key, draw=0) -> tuple[object, Evaluation]:
        """The first states and the record of an evaluation of ``policy`` (normaliser,
        policy parameters); ``draw`` 0 starts the episodes that every evaluation starts
        from ``key``, another its own ones."""
        e, k = self.e, self.num_eval_tasks
        starts = jnp.where(draw == 0, key, jax.random.fold_in(key, draw))  # (2,) uint32
        states = self.eval_env.reset(jax.random.split(starts, e))
        row = wrappers.batch_offset(e) + jnp.arange(e)  # (E,) global row index
        evaluation = Evaluation(  # tasks as the balanced reset assigned them
            policy=policy,
            key=key,
            task=wrappers.balanced_task_indices(e, k, row[0]).astype(jnp.int32),
            quota=eval_quota(row, k, self.rows_per_task, self.eval_episodes).astype(jnp.int32),
            ended=jnp.zeros((e,), jnp.int32),
            totals={name: jnp.zeros((k,)) for name in ("episodes", *states.info["episode_metrics"])},
            policy_steps=jnp.zeros((), jnp.int32),
        )
        return states, evaluation

    def record(self, evaluation: Evaluation, info: dict) -> Evaluation:
        """Counts the evaluation episodes that ended in this policy step (``info``: the
        evaluation rows' state info after it). A row whose quota has ended runs on, never
        counted again: freezing it would cost a select of every state leaf each policy step
        and save no physics (the batch steps every row)."""
        ended = evaluation.active & (info["episode_done"] > 0)  # (E,)
        per_task = jax.nn.one_hot(evaluation.task, self.num_eval_tasks) * ended[:, None]  # (E, K)
        totals = dict(evaluation.totals)
        totals["episodes"] = totals["episodes"] + per_task.sum(0)
        for k, v in info["episode_metrics"].items():
            totals[k] = totals[k] + v @ per_task
        return evaluation.replace(ended=evaluation.ended + ended, totals=totals,
                                  policy_steps=evaluation.policy_steps + jnp.any(evaluation.active))

    # --- SGD ----------------------------------------------------------------------------
    def minibatch_step(self, carry, data: types.Transition, normalizer, h: Hyper):
        p = self.p
        params, optimizer_state, key = carry
        key, key_loss = jax.random.split(key)
        loss = functools.partial(
            ppo_losses.compute_ppo_loss, ppo_network=self.nets, entropy_cost=h.entropy_cost,
            discounting=p.discounting, reward_scaling=h.reward_scaling, gae_lambda=p.gae_lambda,
            clipping_epsilon=h.clipping_epsilon, normalize_advantage=True,
        )
        (_, metrics), grads = gradients.loss_and_pgrad(loss, pmap_axis_name=AXIS, has_aux=True)(
            params, normalizer, data, key_loss)
        updates, optimizer_state = self.optimizer.update(grads, optimizer_state)
        updates = jax.tree.map(lambda u: -h.learning_rate * u, updates)
        return (optax.apply_updates(params, updates), optimizer_state, key), metrics

    def sgd_step(self, carry, _, data: types.Transition, normalizer, h: Hyper):
        """One pass over the batch in shuffled minibatches."""
        params, optimizer_state, key = carry
        key, key_perm, key_grad = jax.random.split(key, 3)

        def minibatches(x):  # (B, T, ...) -> (num_minibatches, B / num_minibatches, T, ...)
            x = jax.random.permutation(key_perm, x)
            return jnp.reshape(x, (self.p.num_minibatches, -1) + x.shape[1:])

        (params, optimizer_state, _), metrics = jax.lax.scan(
            functools.partial(self.minibatch_step, normalizer=normalizer, h=h),
            (params, optimizer_state, key_grad), jax.tree.map(minibatches, data))
        return (params, optimizer_state, key), metrics

    # --- The training step ------------------------------------------------------------
    def unroll(self, state: LoopState, key):
        """Every env's ``unrolls`` x unroll_length policy steps: (env states, evaluation),
        (transitions (unrolls * T, N, ...), the ended training episodes' metric sums)."""
        n, learner = self.n, state.learner
        explore = self.make_policy((learner.normalizer, learner.params.policy))
        judge = self.make_policy(state.evaluation.policy, deterministic=True)

        def env_step(carry, key):
            states, evaluation = carry
            actions, extras = explore(states.obs[:n], key)  # (N, A)
            judged, _ = judge(states.obs[n:], key)  # (E, A)
            nxt = self.env.step(states, jnp.concatenate([actions, judged]))
            evaluation = self.record(evaluation, _rows(nxt.info, n))
            train = _rows(nxt, 0, n)
            transition = types.Transition(
                observation=states.obs[:n], action=actions, reward=train.reward,
                discount=1 - train.done, next_observation=train.obs,
                extras={"policy_extras": extras, "state_extras": {"truncation": train.info["truncation"]}},
            )
            done = train.info["episode_done"]  # (N,)
            ended = {k: jnp.sum(v * done) for k, v in train.info["episode_metrics"].items()}
            ended["episodes"] = jnp.sum(done)
            return (nxt, evaluation), (transition, ended)

        length = self.unrolls * self.p.unroll_length
        return jax.lax.scan(env_step, (state.env, state.evaluation), jax.random.split(key, length))

    def learn(self, learner: Learner, data: types.Transition, key, h: Hyper):
        """The updates of one batch (``unroll``'s transitions): (learner, losses)."""
        p, n, unrolls = self.p, self.n, self.unrolls

        def by_trajectory(x):  # (unrolls * T, N, ...) -> (unrolls * N, T, ...)
            x = jnp.reshape(x, (unrolls, p.unroll_length, n) + x.shape[2:])
            return jnp.reshape(jnp.swapaxes(x, 1, 2), (unrolls * n, p.unroll_length) + x.shape[3:])

        data = jax.tree.map(by_trajectory, data)
        normalizer = learner.normalizer
        if p.normalize_observations:
            normalizer = running_statistics.update(normalizer, data.observation, pmap_axis_name=AXIS)
        with jax.default_matmul_precision(p.sgd_precision):  # acting and physics keep the loop's "highest"
            (params, optimizer_state, _), losses = jax.lax.scan(
                functools.partial(self.sgd_step, data=data, normalizer=normalizer, h=h),
                (learner.params, learner.optimizer_state, key), None, length=p.num_updates_per_batch)
        return Learner(params, optimizer_state, normalizer), losses

    def training_step(self, state: LoopState, h: Hyper, stop_request):
        key, key_unroll, key_sgd = jax.random.split(state.key, 3)
        (states, evaluation), (data, ended) = self.unroll(state, key_unroll)
        learner, losses = self.learn(state.learner, data, key_sgd, h)
        state = LoopState(learner, states, evaluation, key)
        report = StepReport(
            episodes=jax.lax.psum(jax.tree.map(jnp.sum, ended), AXIS),
            evaluation=jax.lax.psum(evaluation.totals, AXIS),
            evaluation_remaining=jax.lax.psum(
                jax.nn.one_hot(evaluation.task, self.num_eval_tasks).T @ (evaluation.quota - evaluation.ended),
                AXIS),
            evaluation_running=jax.lax.psum(jnp.sum(evaluation.active), AXIS),
            losses=jax.lax.pmean(jax.tree.map(jnp.mean, losses), AXIS),
            stop=jax.lax.psum(stop_request.astype(jnp.int32), AXIS) > 0,
        )
        return state, report

    # --- Start and evaluation snapshots -------------------------------------------------
    def init(self, local_key, global_key) -> LoopState:
        nets, env = self.nets, self.env
        key_policy, key_value = jax.random.split(global_key)  # the same on every device
        policy = init_policy(nets, key_policy, self.p.initial_action_std, self.p.initial_action_mean)
        params = ppo_losses.PPONetworkParams(policy=policy, value=nets.value_network.init(key_value))
        obs_spec = specs.Array((env.observation_size,), jnp.dtype("float32"))
        learner = Learner(params, self.optimizer.init(params), running_statistics.init_state(obs_spec))
        key_env, key_eval, key = jax.random.split(local_key, 3)
        train_states = env.reset(jax.random.split(key_env, self.n))
        eval_states, evaluation = self.new_evaluation((learner.normalizer, params.policy), key_eval)
        states = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), train_states, eval_states)
        return runtime.strip_weak_types(LoopState(learner, states, evaluation, key))

    def begin_evaluation(self, state: LoopState, draw) -> LoopState:
        """The next evaluation: of the learner's snapshot now (``draw`` 0), or a confirmation
        of the snapshot just judged (``draw`` > 0, its place in the streak)."""
        learner = state.learner
        policy = jax.tree.map(lambda judged, now: jnp.where(draw > 0, judged, now),
                              state.evaluation.policy, (learner.normalizer, learner.params.policy))
        eval_states, evaluation = self.new_evaluation(policy, state.evaluation.key, draw)
        return runtime.strip_weak_types(
            state.replace(env=_put_rows(state.env, self.n, eval_states), evaluation=evaluation))


def first_replica(tree):
    """Device 0's copy of a ``pmap`` output or of its host arrays (identical on every device
    where replicated), as numpy arrays."""
    def one(x):
        return np.asarray(x.addressable_shards[0].data if isinstance(x, jax.Array) else x)[0]
    return jax.tree.map(one, tree)


def to_host(tree):
    """This process's share of a ``pmap``ped state, as numpy arrays (a leading device axis):
    copies, so the next step may take the device buffers back."""
    return jax.tree.map(lambda x: np.stack([np.asarray(s.data)[0] for s in x.addressable_shards]), tree)


def to_devices(tree):
    """Host arrays with a leading device axis, placed as the stages' ``pmap`` places its
    outputs, on a mesh of the same axis name (any other placement makes the next call of a
    stage compile again)."""
    return jax.pmap(lambda x: x, axis_name=AXIS)(tree)
