"""Batched evaluation of an exported ``policy.npz``: per-task table, JSON and plots.

``evaluate(cfg)`` runs the deterministic policy (the Gaussian's mean) on every task for
``cfg.episodes`` episodes with random start deviations, all environments in one batch.
It answers the next questions too: a (speed, turn rate) grid with a success heatmap
(``--grid``), other start poses (``--start-radius/-elevation/-azimuth``), action latency
(``--action-delay``), observation noise (``--obs-noise``), a video (``--video``) and a
whole suite of conditions (``--suite robust``, ``mjx_landing/suite.py``).

The episodes run under nominal conditions -- the policy's own environment config with
every randomisation off and the paper's start pose (``randomize.nominal``), whatever the
policy was trained with -- and the flags switch single randomisations on through the same
``EnvConfig`` fields the training environment uses: one implementation of each.
"""

import dataclasses
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_landing import constants as C
from mjx_landing import physics as P
from mjx_landing import cache, compat, figures, files, inference, ppo, randomize, video
from mjx_landing.config import EnvConfig, EvalConfig, env_kwargs_from_json
from mjx_landing.eval_inputs import (parse_tasks, parse_grid, DEFAULT_EPISODES, check_flags, check_video_rate,
                                     flag_overrides, configured)
from mjx_landing.env import OBSERVATION_NAMES, LandingEnv


def jax_policy(policy: inference.NumpyPolicy):
    """The npz policy as a jittable function obs (..., 8) -> action (..., 3) in [-1, 1]."""
    mean, std = jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_std)
    weights = [jnp.asarray(w) for w in policy.weights]
    biases = [jnp.asarray(b) for b in policy.biases]
    act = ppo.ACTIVATIONS[policy.metadata["activation"]]

    def apply(obs):
        x = (obs - mean) / std
        for i, (w, b) in enumerate(zip(weights, biases)):
            x = jnp.dot(x, w, precision=jax.lax.Precision.HIGHEST) + b
            if i < len(weights) - 1:
                x = act(x)
        return jnp.tanh(x[..., : policy.action_size])

    return apply


def env_config_of(policy: inference.NumpyPolicy) -> EnvConfig:
    """The environment the policy was trained in (from its metadata)."""
    stored = policy.metadata.get("env_config", {})
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    return EnvConfig(**env_kwargs_from_json({k: v for k, v in stored.items() if k in fields}))


def rollout(env: LandingEnv, act, tasks, keys, domains=None, film: bool = False):
    """Runs one episode per (task, key) to its end; returns (drone0, records, qpos0).

    tasks (B, 2), keys (B, key); ``domains``: a batched ``randomize.Domain`` (B, ...) to
    run the episodes with, or None: each drawn by ``env.reset_with_task`` from the key.
    Records have a leading time axis (T, B, ...): ``policy_action`` is what the policy
    computed from its (possibly noisy) observation, ``action`` what was applied (the
    delay line's output), ``command`` the UGV's command; only with ``film``, ``frames``
    (T, B, control_steps, nq): the full state after every control interval of each policy
    step (``env.step_filmed``), what a video shows. drone0 (B, 3) and qpos0 (B, nq) are
    the start states.
    """
    def one(task, key, domain):
        state = env.reset_with_task(key, task, domain)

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
                   for k in (*C.TERMINATIONS, "time_to_land", "touchdown_offset")},
                "reward": jnp.where(done, 0.0, nxt.reward),
                "policy_action": computed,
                "action": action,
                "command": nxt.info["task"],
            }
            if film:
                record["frames"] = frames
            return (nxt, done | (nxt.done > 0)), record

        drone0, *_ = P.drone_pose(env.physics, state.pipeline_state)
        _, records = jax.lax.scan(step, (state, jnp.array(False)), None, length=env.config.episode_length)
        return drone0, records, state.pipeline_state.qpos

    if domains is None:
        drone0, records, qpos0 = jax.vmap(lambda t, k: one(t, k, None))(tasks, keys)
    else:
        drone0, records, qpos0 = jax.vmap(one)(tasks, keys, domains)
    return drone0, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), records), qpos0


def draw_domains(env: LandingEnv, tasks, keys, config: EnvConfig | None = None):
    """The batched ``randomize.Domain`` that ``env.reset_with_task`` draws for each (task,
    key) (B, ...); ``config``: draw from that config's ranges (see ``env.draw_domain``).

    Drawn eagerly, op by op: a jitted draw would compile a program for every config (a
    suite's conditions), about 2.5 s each on a CPU against 0.1 s. (Its float32 rounding
    may differ from the same draw inside a compiled reset in the last bit.)"""
    return jax.vmap(lambda k, t: env.draw_domain(k, t, config))(keys, tasks)


def make_rollout_fn(env: LandingEnv, policy: inference.NumpyPolicy, film: bool = False,
                    chunk: int | None = None, on_chunk=None):
    """The jitted ``rollout`` of ``policy`` in ``env``: (tasks, keys, domains=None) ->
    (drone0, records, qpos0), at full float32 matmul precision (as the numpy policy).

    The domains are drawn beforehand when not given (``draw_domains``), so the rollout's
    program depends on which randomisations ``env`` has, not on their ranges: every
    condition of a suite, and every draw, runs in the same one.
    ``chunk``: run at most this many episodes at once (the last chunk padded, so one
    program serves all) and join the results; None: the whole batch at once.
    ``on_chunk(done, total)``: called once each chunk has finished (episodes so far, all).
    """
    run = jax.jit(lambda t, k, d: rollout(env, jax_policy(policy), t, k, d, film=film))

    def whole(*inputs):
        with jax.default_matmul_precision("highest"):
            return run(*inputs)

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


def summarise(tasks, records, episodes: int) -> list[dict]:
    """Per-task rates and means from the rollout records (numpy arrays)."""
    out = []
    active = records["active"]  # (T, B)
    ended = records["done"] > 0
    for i, (v, w) in enumerate(tasks):
        sl = slice(i * episodes, (i + 1) * episodes)
        landed = records["landed"][:, sl].sum(0) > 0
        collided = records["collided"][:, sl].sum(0) > 0
        oob = records["out_of_bounds"][:, sl].sum(0) > 0
        nonfinite = records["nonfinite"][:, sl].sum(0) > 0
        timed_out = ~ended[:, sl].any(0)
        t_land = records["time_to_land"][:, sl].sum(0)
        offset = records["touchdown_offset"][:, sl].sum(0)
        act = active[:, sl]
        motion = records["ugv_motion"][:, sl]
        mean_active = lambda x: float((x * act).sum() / max(act.sum(), 1))
        out.append({
            "task": [float(v), float(w)],
            "episodes": episodes,
            "success_pct": 100.0 * float(landed.mean()),
            "collided_pct": 100.0 * float(collided.mean()),
            "out_of_bounds_pct": 100.0 * float(oob.mean()),
            "timed_out_pct": 100.0 * float(timed_out.mean()),
            "nonfinite_pct": 100.0 * float(nonfinite.mean()),
            "time_to_land_s": float(t_land[landed].mean()) if landed.any() else None,
            "touchdown_offset_m": float(offset[landed].mean()) if landed.any() else None,
            "ugv_speed_mps": mean_active(motion[..., 0]),
            "ugv_turn_rate_radps": mean_active(motion[..., 1]),
            "episode_reward": float(records["reward"][:, sl].sum(0).mean()),
        })
    return out


def format_table(rows: list[dict]) -> str:
    head = (f"{'task (v m/s, w rad/s)':>22} {'success':>8} {'collided':>9} {'out':>6} "
            f"{'timeout':>8} {'t_land s':>9} {'offset m':>9} {'ugv v':>7} {'ugv w':>7}")
    lines = [head, "-" * len(head)]
    fmt = lambda x, spec: "-" if x is None else format(x, spec)
    for r in rows:
        v, w = r["task"]
        lines.append(
            f"{f'({v:.2f}, {w:+.3f})':>22} {r['success_pct']:7.1f}% {r['collided_pct']:8.1f}% "
            f"{r['out_of_bounds_pct']:5.1f}% {r['timed_out_pct']:7.1f}% "
            f"{fmt(r['time_to_land_s'], '9.2f'):>9} {fmt(r['touchdown_offset_m'], '9.3f'):>9} "
            f"{r['ugv_speed_mps']:7.3f} {r['ugv_turn_rate_radps']:+7.3f}"
        )
    return "\n".join(lines)


def nominal_env_config(cfg: EvalConfig, policy: inference.NumpyPolicy) -> EnvConfig:
    """The policy's environment under nominal conditions (``randomize.nominal``), with
    ``--episode-length`` if given."""
    env_cfg = randomize.nominal(env_config_of(policy))
    if cfg.episode_length is not None:
        env_cfg = dataclasses.replace(env_cfg, episode_length=cfg.episode_length)
    return env_cfg


def episode_inputs(cfg: EvalConfig, env: LandingEnv, tasks):
    """(tasks (B, 2), keys (B, key), domains (B, ...)) of every task's ``cfg.episodes``
    episodes, task i's in rows i * episodes to (i + 1) * episodes - 1; the domains drawn once
    (``draw_domains``), so a replay of some rows (``run_filmed``) starts them alike."""
    task_arr = jnp.repeat(jnp.asarray(tasks, dtype=jnp.float32), cfg.episodes, axis=0)  # (B, 2)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), task_arr.shape[0])
    return task_arr, keys, draw_domains(env, task_arr, keys)


def run_episodes(cfg: EvalConfig, env: LandingEnv, policy, inputs, stream):
    """The episodes of ``inputs`` (``episode_inputs``) in one batch (in chunks on jax 0.10's
    CPU): (start positions, records as numpy arrays, start qpos)."""
    print(f"evaluating {policy.metadata.get('env_steps', '?')}-step policy {cfg.policy} on "
          f"{inputs[0].shape[0] // cfg.episodes} tasks x {cfg.episodes} episodes, action delay "
          f"{cfg.action_delay} steps, observation noise {cfg.obs_noise} (compiling...)", file=stream, flush=True)
    return run_rollout(env, policy, *inputs, compile_cache=cfg.compile_cache, stream=stream)


def run_filmed(cfg: EvalConfig, env: LandingEnv, policy, inputs, stream):
    """The first episode of each task of ``inputs`` again -- the same task, key and domain --
    with the state after every control interval recorded (``rollout``'s ``frames``): what
    ``video.write`` renders. Only these episodes pay for the frames. (records, qpos0)."""
    filmed = jax.tree.map(lambda x: x[::cfg.episodes], inputs)
    print(f"filming the first episode of each of {filmed[0].shape[0]} task(s) at the control rate "
          "(compiling...)", file=stream, flush=True)
    _, records, qpos0 = run_rollout(env, policy, *filmed, compile_cache=cfg.compile_cache, stream=stream,
                                    film=True)
    return records, qpos0


def run_rollout(env: LandingEnv, policy, tasks, keys, domains=None, *, compile_cache: str, stream,
                film: bool = False):
    """``make_rollout_fn``'s rollout of these episodes (B,), in chunks with a progress line
    each where jax 0.10's CPU needs them: (drone0, records, qpos0) as numpy arrays."""
    chunk = compat.cpu_lapack_chunk(tasks.shape[0], jax.default_backend())
    if chunk:
        print(f"jax {jax.__version__} on a CPU: running the episodes {chunk} at a time (larger "
              "batches can deadlock its LAPACK; see the README's troubleshooting)", file=stream, flush=True)
    cache.enable(compile_cache)
    run = make_rollout_fn(env, policy, film=film, chunk=chunk,
                          on_chunk=ChunkProgress(stream, chunk) if chunk else None)
    return jax.tree.map(np.asarray, run(tasks, keys, domains))


def write_grid(cfg: EvalConfig, speeds, turn_rates, rows, base: dict, env_cfg: EnvConfig, stream) -> None:
    """``--grid``: the success heatmap PNG and its JSON, and the matrix printed."""
    success = np.array([r["success_pct"] for r in rows]).reshape(len(speeds), len(turn_rates))
    out = pathlib.Path(cfg.grid_out)
    grid_json = out.with_name(out.name + ".json")
    files.write_json(grid_json, {**base, "speeds_mps": speeds, "turn_rates_radps": turn_rates,
                                 "success_pct": success.tolist(),
                                 "training_tasks": [list(t) for t in env_cfg.tasks], "tasks": rows})
    title = (f"landing success, {cfg.episodes} episode(s) per cell\n"
             f"action delay {cfg.action_delay} steps, observation noise {cfg.obs_noise}")
    png = figures.plot_grid(out.with_name(out.name + ".png"), speeds, turn_rates, success, env_cfg.tasks,
                            C.UNSEEN_TASK, title)
    print("success % by speed (rows, m/s) and turn rate (columns, rad/s):", file=stream)
    print("        " + " ".join(f"{w:+6.2f}" for w in turn_rates), file=stream)
    for v, row in zip(speeds, success):
        print(f"{v:6.3f}  " + " ".join(f"{x:6.1f}" for x in row), file=stream)
    print(f"wrote {png} and {grid_json}", file=stream)


def evaluate(cfg: EvalConfig, stream=sys.stdout) -> list[dict]:
    """Loads the policy, runs every task, prints the table; writes JSON, plots, the grid
    heatmap and the video if asked. With ``cfg.suite``: ``suite.run`` (a list of
    conditions instead of per-task rows)."""
    check_flags(cfg)
    if cfg.suite is not None:
        from mjx_landing import suite

        return suite.run(cfg, stream)
    cfg = dataclasses.replace(cfg, episodes=cfg.episodes or DEFAULT_EPISODES)
    if cfg.grid is not None:
        speeds, turn_rates = parse_grid(cfg.grid)
        tasks = [(v, w) for v in speeds for w in turn_rates]
    else:
        tasks = parse_tasks(cfg.tasks)
    policy = inference.load_policy(cfg.policy, expected_observation_size=len(OBSERVATION_NAMES))
    env_cfg = nominal_env_config(cfg, policy)
    check_video_rate(cfg, env_cfg)
    env = LandingEnv(configured(env_cfg, flag_overrides(cfg, env_cfg)))
    inputs = episode_inputs(cfg, env, tasks)
    drone0, records, _ = run_episodes(cfg, env, policy, inputs, stream)
    rows = summarise(tasks, records, cfg.episodes)
    print(format_table(rows), file=stream, flush=True)
    c = env.config
    conditions = {
        "episode_length": c.episode_length, "start_radius_m": list(c.start_radius),
        "start_elevation_rad": list(c.start_elevation), "start_azimuth_rad": list(c.start_azimuth),
        "start_deviation_m": c.start_deviation, "action_delay_steps": cfg.action_delay,
        "obs_noise_std": cfg.obs_noise,
    }
    base = {"policy": str(cfg.policy), "episodes_per_task": cfg.episodes, "seed": cfg.seed,
            "device": jax.devices()[0].device_kind, "conditions": conditions}
    if cfg.json:
        files.write_json(cfg.json, {**base, "tasks": rows})
        print(f"wrote {cfg.json}", file=stream)
    if cfg.grid is not None:
        write_grid(cfg, speeds, turn_rates, rows, base, c, stream)
    if cfg.plots:
        for p in figures.plot_trajectories(pathlib.Path(cfg.plots), tasks, drone0, records, cfg.episodes, env.dt):
            print(f"wrote {p}", file=stream)
    if cfg.video:
        video.write(cfg, env, tasks, run_filmed(cfg, env, policy, inputs, stream), records, stream)
    return rows
