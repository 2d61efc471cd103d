"""Small Brax wrappers for the landing task.

- ``BalancedTaskVmap``: vectorises the env; environment ``i`` of the global batch (across
  devices and hosts) gets task ``i mod T``, so every task has floor(N/T) or ceil(N/T) of
  the N environments, perturbed by the config's ``task_jitter``. With a ``task_box``
  (``--preset robust``) every environment draws its task from the box instead.
- ``FreshStartAutoReset``: like Brax's ``AutoResetWrapper`` but a finished episode starts
  again from a newly drawn start pose and randomisation (``randomize.Domain``), keeping
  its environment's task (the one it was assigned, not a command change's) -- or, with a
  ``task_box``, drawing a new one from it.

- ``StaggeredStarts``: the first episode of each environment starts at a random step of the
  time limit, so the batch's episodes do not end in lockstep.

Everything lives in ``state.info``, so any trainer of the Brax Env API (``reset(rng)``,
``step(state, action)``) under ``jit``/``vmap``/``pmap`` gets the randomisation.
"""

import jax
import jax.numpy as jnp
from brax.envs import base
from brax.envs.wrappers import training as brax_training

from mjx_landing.task import randomize

PMAP_AXIS = "i"  # the axis name Brax's PPO pmaps over
# fold_in numbers of the draws these wrappers make from an environment's reset key k: each
# a stream of its own, apart from each other and from reset_with_task's split of the same k.
JITTER_STREAM, BOX_STREAM, STAGGER_STREAM = 2, 3, 4


def batch_offset(batch_size: int):
    """Global index of this device's first environment (0 outside ``pmap``). A ``pmap``
    over several processes numbers its devices globally, so the axis index alone places a
    device among every process's."""
    try:
        device = jax.lax.axis_index(PMAP_AXIS)
    except NameError:  # not inside pmap: a single device
        device = 0
    return device * batch_size


def balanced_task_indices(batch_size: int, num_tasks: int, offset=0):
    """Task index of each of ``batch_size`` environments: (offset + i) mod num_tasks."""
    return (offset + jnp.arange(batch_size)) % num_tasks


def jittered_tasks(rng: jax.Array, tasks: jax.Array, jitter) -> jax.Array:
    """``tasks`` (N, 2) plus a uniform draw in [-jitter, +jitter] per column, one key per
    row (``rng`` (N, key)); jitter (2,) in (m/s, rad/s)."""
    half = jnp.asarray(jitter, dtype=tasks.dtype)  # (2,)
    unit = lambda k: jax.random.uniform(jax.random.fold_in(k, JITTER_STREAM), (2,), minval=-1.0)
    draw = jax.vmap(unit)(rng)  # (N, 2)
    return tasks + half * draw  # (N, 2)


def episode_tasks(env, rng: jax.Array, assigned: jax.Array) -> jax.Array:
    """The tasks (N, 2) of the episodes that start with keys ``rng`` (N, key): the
    environments' ``assigned`` tasks (N, 2), or fresh draws from ``env.config.task_box``."""
    box = env.config.task_box
    if box is None:
        return assigned
    return jax.vmap(lambda k: randomize.box_task(jax.random.fold_in(k, BOX_STREAM), box))(rng)


class BalancedTaskVmap(base.Wrapper):
    """Vectorises ``LandingEnv`` over a batch of keys with tasks assigned round-robin,
    each perturbed once by ``config.task_jitter`` (or drawn from ``config.task_box``)."""

    def reset(self, rng: jax.Array) -> base.State:
        n = rng.shape[0]
        env = self.env.unwrapped
        index = balanced_task_indices(n, env.num_tasks, batch_offset(n))
        tasks = jittered_tasks(rng, env.task(index), env.config.task_jitter)  # (N, 2)
        return jax.vmap(env.reset_with_task)(rng, episode_tasks(env, rng, tasks))

    def step(self, state: base.State, action: jax.Array) -> base.State:
        return jax.vmap(self.env.step)(state, action)


class FreshStartAutoReset(base.Wrapper):
    """Resets finished environments with a new random start pose and randomisation, and the
    same assigned task (or one newly drawn from the task box)."""

    def step(self, state: base.State, action: jax.Array) -> base.State:
        if "steps" in state.info:
            state.info["steps"] = jnp.where(state.done, 0.0, state.info["steps"])
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)

        keys = jax.vmap(jax.random.split)(state.info["rng"])  # (N, 2, key)
        env = self.env.unwrapped
        tasks = episode_tasks(env, keys[:, 1], state.info["assigned_task"])  # (N, 2)
        fresh = jax.vmap(env.reset_with_task)(keys[:, 1], tasks)

        def where_done(new, old):
            done = jnp.reshape(state.done, state.done.shape + (1,) * (old.ndim - 1))
            return jnp.where(done, new, old)

        info = dict(state.info)
        for key in fresh.info:
            info[key] = jax.tree.map(where_done, fresh.info[key], state.info[key])
        info["rng"] = jnp.where(state.done[:, None], keys[:, 0], state.info["rng"])
        return state.replace(
            pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state),
            obs=where_done(fresh.obs, state.obs),
            info=info,
        )


class StaggeredStarts(base.Wrapper):
    """Sets the time-limit counter of each environment's first episode (Brax's
    ``EpisodeWrapper`` ``info["steps"]``) to a uniform draw in [0, episode_length): that
    episode is truncated sooner, and the batch's episodes end at spread-out steps ever after.

    Without it, once a policy stops crashing every environment times out at the same step,
    and each unroll of the batch holds the same stretch of every episode (all of them 20
    steps after the start, then all 20 steps later, ...). The truncation is a time limit to
    PPO (the value is bootstrapped), and the policy never sees the counter."""

    def __init__(self, env: base.Env, episode_length: int):
        super().__init__(env)
        self.episode_length = episode_length

    def reset(self, rng: jax.Array) -> base.State:
        state = self.env.reset(rng)
        draw = lambda k: jax.random.randint(jax.random.fold_in(k, STAGGER_STREAM), (), 0, self.episode_length)
        steps = jax.vmap(draw)(rng)
        state.info["steps"] = steps.astype(state.info["steps"].dtype)  # (N,)
        return state


def wrap_for_training(env, episode_length: int, staggered: bool = False):
    """The batch the trainer steps: balanced tasks, Brax's episode bookkeeping (time limit,
    episode metrics), fresh-start auto-reset, and with ``staggered`` the first episodes'
    ``StaggeredStarts``. (Randomisation lives in the env itself.)"""
    env = BalancedTaskVmap(env)
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat=1)
    if staggered:
        env = StaggeredStarts(env, episode_length)
    return FreshStartAutoReset(env)
