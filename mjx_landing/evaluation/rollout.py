"""Evaluation episodes in one batch: an exported policy's deterministic rollout, each
episode run to its end and then frozen, with its per-step records; the batch stops
stepping once every episode has ended.

The episodes run under nominal conditions -- the policy's own environment config with
every randomisation off and the paper's start pose (``randomize.nominal``) -- unless a
caller switches single randomisations on through the same ``EnvConfig`` fields the
training environment uses, or hands in each episode's ``randomize.Domain``.
``evaluate`` (eval.py's table) and ``suite`` (a row per condition) both run on this.
"""

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_landing import runtime
from mjx_landing.evaluation.config import EvalConfig
from mjx_landing.policy import inference
from mjx_landing.policy.jax_policy import jax_policy
from mjx_landing.sim import plant as P
from mjx_landing.task import endings, randomize
from mjx_landing.task.config import EnvConfig, env_kwargs_from_json
from mjx_landing.task.env import EPISODE_METRICS, LandingEnv


def env_config_of(policy: inference.NumpyPolicy) -> EnvConfig:
    """The environment the policy was trained in (from its metadata)."""
    stored = policy.metadata.get("env_config", {})
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    return EnvConfig(**env_kwargs_from_json({k: v for k, v in stored.items() if k in fields}))


SEGMENT_STEPS = 20
"""Policy steps run between two checks of whether every episode of the batch has ended
(4 s of flight): the rollout stops at the first check that finds them all ended."""


def segment_steps(episode_length: int) -> int:
    """The largest divisor of ``episode_length`` up to ``SEGMENT_STEPS``: the rollout's
    segments tile the episode exactly."""
    return max(d for d in range(1, min(SEGMENT_STEPS, episode_length) + 1) if episode_length % d == 0)


def episode_step(env: LandingEnv, act, film: bool = False):
    """One policy step of one episode, for ``lax.scan``: (state, done) -> ((state, done),
    record). An ended episode (done) keeps its state, and its record repeats it with its
    ending and reward entries zeroed."""
    def step(carry, _):
        state, done = carry
        computed = act(state.obs)
        nxt, frames = env.step_filmed(state, computed) if film else (env.step(state, computed), None)
        action = computed
        if "action_buffer" in nxt.info:
            action = randomize.delayed(nxt.info["action_buffer"], nxt.info["domain"].action_delay)
        nxt = jax.tree.map(lambda a, b: jnp.where(done, a, b), state, nxt)
        data = nxt.pipeline_state
        drone, *_ = P.drone_pose(env.physics, data)
        ugv, *_ = P.ugv_pose(env.physics, data)
        record = {
            "active": ~done,
            "drone": drone,
            "ugv": ugv,
            "ugv_motion": P.ugv_motion(env.physics, data),
            "done": nxt.done,
            # Counted on the ending step only: a finished episode stays frozen.
            **{k: jnp.where(done, 0.0, nxt.metrics[k])
               for k in (*(e.name for e in endings.terminations()), *EPISODE_METRICS)},
            "reward": jnp.where(done, 0.0, nxt.reward),
            **{k: jnp.where(done, 0.0, v) for k, v in nxt.metrics.items() if k.startswith("reward/")},
            "policy_action": computed,
            "action": action,
            "command": nxt.info["task"],
        }
        if film:
            record["frames"] = frames
        return (nxt, done | (nxt.done > 0)), record

    return step


def rollout(env: LandingEnv, act, tasks, keys, domains=None, film: bool = False,
            stop_when_ended: bool = True):
    """Runs one episode per (task, key) to its end; returns (drone0, records, qpos0).

    tasks (B, 2), keys (B, key); ``domains``: a batched ``randomize.Domain`` (B, ...) to
    run the episodes with, or None: each drawn by ``env.reset_with_task`` from the key.
    Records have a leading time axis (T, B, ...), T the episode length: ``policy_action``
    is what the policy computed from its (possibly noisy) observation, ``action`` what was
    applied (the delay line's output), ``command`` the UGV's command; only with ``film``,
    ``frames`` (T, B, control_steps, nq): the full state after every control interval of
    each policy step (``env.step_filmed``), what a video shows. drone0 (B, 3) and qpos0
    (B, nq) are the start states.

    An ended episode is frozen: each later step records its last state again. The batch is
    stepped in segments of ``segment_steps`` policy steps and stops once every episode has
    ended; the steps it skips would all have recorded that frozen state, so their records
    are filled with it: the result is the full-length rollout's, at the cost of the
    episodes' own lengths. ``stop_when_ended=False`` steps all T steps (what
    ``tests/test_training.py`` compares the early stop with).
    """
    step = episode_step(env, act, film)
    reset = lambda task, key, domain: env.reset_with_task(key, task, domain)
    if domains is None:
        states = jax.vmap(lambda t, k: reset(t, k, None))(tasks, keys)
    else:
        states = jax.vmap(reset)(tasks, keys, domains)
    drone0 = jax.vmap(lambda d: P.drone_pose(env.physics, d)[0])(states.pipeline_state)  # (B, 3)
    length = env.config.episode_length
    seg = segment_steps(length)
    time_major = lambda tree: jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), tree)
    run_segment = jax.vmap(lambda carry: jax.lax.scan(step, carry, None, length=seg))
    carry0 = (states, jnp.zeros(tasks.shape[0], bool))
    shapes = jax.eval_shape(lambda c: time_major(run_segment(c)[1]), carry0)  # (seg, B, ...)
    records0 = jax.tree.map(lambda x: jnp.zeros((length, *x.shape[1:]), x.dtype), shapes)  # (T, B, ...)

    def more(loop):
        i, (_, done), _ = loop
        return (i * seg < length) & ~(stop_when_ended & jnp.all(done))

    def segment(loop):
        i, carry, records = loop
        carry, part = run_segment(carry)
        records = jax.tree.map(lambda r, p: jax.lax.dynamic_update_slice_in_dim(r, p, i * seg, axis=0),
                               records, time_major(part))
        return i + 1, carry, records

    i, carry, records = jax.lax.while_loop(more, segment, (0, carry0, records0))
    _, frozen = jax.vmap(lambda c: step(c, None))(carry)  # (B, ...): what every skipped step records
    skipped = jnp.arange(length) >= i * seg  # (T,)
    records = jax.tree.map(
        lambda r, f: jnp.where(skipped.reshape((length,) + (1,) * (r.ndim - 1)), f[None], r), records, frozen)
    return drone0, records, states.pipeline_state.qpos


def draw_domains(env: LandingEnv, tasks, keys, config: EnvConfig | None = None):
    """The batched ``randomize.Domain`` that ``env.reset_with_task`` draws for each (task,
    key) (B, ...); ``config``: draw from that config's ranges (see ``env.draw_domain``).

    Drawn eagerly, op by op: a jitted draw would compile a program for every config (a
    suite's conditions), about 2.5 s each on a CPU against 0.1 s. (Its float32 rounding
    may differ from the same draw inside a compiled reset in the last bit.)"""
    return jax.vmap(lambda k, t: env.draw_domain(k, t, config))(keys, tasks)


COMPILE_NOTE = ("about 1-3 min on a CPU the first time, read from the compile cache after "
                "(each new tasks x episodes shape compiles once)")


def make_rollout_fn(env: LandingEnv, policy: inference.NumpyPolicy, film: bool = False,
                    chunk: int | None = None, on_chunk=None, on_compiled=None):
    """The jitted ``rollout`` of ``policy`` in ``env``: (tasks, keys, domains=None) ->
    (drone0, records, qpos0), at full float32 matmul precision (as the numpy policy).

    The domains are drawn beforehand when not given (``draw_domains``), so the rollout's
    program depends on which randomisations ``env`` has, not on their ranges: every
    condition of a suite, and every draw, runs in the same one.
    ``chunk``: run at most this many episodes at once (the last chunk padded, so one
    program serves all) and join the results; None: the whole batch at once.
    ``on_chunk(done, total)``: called once each chunk has finished (episodes so far, all).
    ``on_compiled(seconds)``: called once the program is built (compiled or read from the cache).
    """
    run = jax.jit(lambda t, k, d: rollout(env, jax_policy(policy), t, k, d, film=film))
    built = {}  # the program compiled ahead of its first call, so its compile is timed alone

    def whole(*inputs):
        with jax.default_matmul_precision("highest"):
            if "program" not in built:
                t = time.monotonic()
                built["program"] = run.lower(*inputs).compile()
                if on_compiled is not None:
                    on_compiled(time.monotonic() - t)
            return built["program"](*inputs)

    def call(tasks, keys, domains=None):
        if domains is None:
            domains = draw_domains(env, tasks, keys)
        n = tasks.shape[0]
        if chunk is None or n <= chunk:
            return whole(tasks, keys, domains)
        pad = -n % chunk
        padded = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])
        inputs = jax.tree.map(padded, (tasks, keys, domains))
        parts = []
        for i in range(0, n + pad, chunk):
            parts.append(whole(*jax.tree.map(lambda x: x[i:i + chunk], inputs)))
            if on_chunk is not None:
                jax.block_until_ready(parts[-1])
                on_chunk(min(i + chunk, n), n)
        drone0 = jnp.concatenate([p[0] for p in parts])[:n]  # (n, 3)
        records = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=1)[:, :n],  # (T, n, ...)
                               *(p[1] for p in parts))
        qpos0 = jnp.concatenate([p[2] for p in parts])[:n]  # (n, nq)
        return drone0, records, qpos0

    return call


class ChunkProgress:
    """Prints a line as each chunk of episodes finishes: episodes done, seconds elapsed and an
    estimate of the time left from the chunks after the first (which also compiles). Every
    chunk costs the same, the padded last one included."""

    def __init__(self, stream, chunk: int):
        self.stream = stream
        self.chunk = chunk  # episodes per chunk
        self.start = time.monotonic()
        self.first_s = None  # seconds when the first chunk finished

    def __call__(self, done: int, total: int) -> None:
        elapsed = time.monotonic() - self.start
        if self.first_s is None:
            self.first_s = elapsed
            left = "compiled"
        else:
            per_chunk = (elapsed - self.first_s) / (math.ceil(done / self.chunk) - 1)
            left = f"about {per_chunk * math.ceil((total - done) / self.chunk):.0f} s left"
        print(f"  episodes {done}/{total} | {elapsed:.0f} s | {left}", file=self.stream, flush=True)


def nominal_env_config(cfg: EvalConfig, policy: inference.NumpyPolicy) -> EnvConfig:
    """The policy's environment under nominal conditions (``randomize.nominal``), with
    ``--episode-length`` if given."""
    env_cfg = randomize.nominal(env_config_of(policy))
    if cfg.episode_length is not None:
        env_cfg = dataclasses.replace(env_cfg, episode_length=cfg.episode_length)
    return env_cfg


def run_rollout(env: LandingEnv, policy, tasks, keys, domains=None, *, compile_cache: str, stream,
                film: bool = False):
    """``make_rollout_fn``'s rollout of these episodes (B,), in chunks with a progress line
    each where jax 0.10's CPU needs them: (drone0, records, qpos0) as numpy arrays."""
    chunk = runtime.cpu_lapack_chunk(tasks.shape[0], jax.default_backend())
    if chunk:
        print(f"jax {jax.__version__} on a CPU: running the episodes {chunk} at a time (larger "
              "batches can deadlock its LAPACK; see the README's troubleshooting)", file=stream, flush=True)
    runtime.enable_compile_cache(compile_cache)
    print(f"compiling the rollout of {chunk or tasks.shape[0]} episodes: {COMPILE_NOTE}", file=stream, flush=True)
    compiled = lambda seconds: print(f"compiled in {seconds:.1f} s", file=stream, flush=True)
    run = make_rollout_fn(env, policy, film=film, chunk=chunk, on_compiled=compiled,
                          on_chunk=ChunkProgress(stream, chunk) if chunk else None)
    return jax.tree.map(np.asarray, run(tasks, keys, domains))
