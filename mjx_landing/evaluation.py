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
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_landing import constants as C
from mjx_landing import physics as P
from mjx_landing import compat, files, inference, ppo, randomize
from mjx_landing.config import EnvConfig, check_ranges, env_kwargs_from_json
from mjx_landing.env import OBSERVATION_NAMES, LandingEnv


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluation of an exported policy."""

    policy: str = "policies/landing.npz"
    """Path of the policy.npz to evaluate."""
    episodes: int | None = None
    """Episodes per task, each with its own random start deviation (default 32; with
    --suite, the suite's: robust 32, robust-ci 8)."""
    tasks: str | None = None
    """Tasks as "v,w;v,w" (m/s, rad/s); default: the 9 training tasks and the unseen one
    (with --suite: the suite's tasks for every condition but the task grid)."""
    suite: str | None = None
    """Run a suite of conditions, a table row each, instead of one: "robust" (issue 15:
    nominal, wide start poses, delay 1 and 2, noise 0.05, mass 0.8 and 1.2, thrust 0.9 and
    1.1, friction 0.5, a command change, a grid over the task box; sized for a GPU) or
    "robust-ci" (the same conditions on 3 tasks, 8 episodes, a 3 x 3 grid: what CI runs on
    a CPU). --json writes every condition's per-task rows, --plots a summary PNG."""
    conditions: str | None = None
    """With --suite: the conditions to run, comma-separated (default: all of the suite's)."""
    seed: int = 0
    """PRNG seed of the start deviations."""
    json: str | None = None
    """Write the per-task results to this JSON file (with --suite: every condition's, see
    mjx_landing/suite.py)."""
    plots: str | None = None
    """Write top-view trajectory plots (paper Fig. 5) into this folder (with --suite: the
    summary PNG, SUITE_suite.png)."""
    episode_length: int | None = None
    """Policy steps per episode (T_max); default: the policy's training value."""
    grid: str | None = None
    """Evaluate a grid of tasks instead of --tasks: "V0:V1:N,W0:W1:M" is N speeds from V0 to
    V1 m/s by M turn rates from W0 to W1 rad/s; "default" is 0:0.4:9,-1:1:9 (training covers
    0.1-0.3 m/s, +-0.785 rad/s). Writes a success heatmap and its data (--grid-out). With
    --suite: the grid of its task-grid condition."""
    grid_out: str = "success_grid"
    """Path prefix of the --grid results: PREFIX.png (heatmap) and PREFIX.json."""
    start_radius: str | None = None
    """Start distance from the landing-area centre, m: "R", or "R0:R1" drawn uniformly per
    episode (default: the training value); the start deviation is added as in training."""
    start_elevation: str | None = None
    """Start elevation angle, rad: "E" or a uniform range "E0:E1" (default: training's)."""
    start_azimuth: str | None = None
    """Start azimuth from +x, rad: "A" or a uniform range "A0:A1" (default: training's)."""
    action_delay: int = 0
    """Latency K in policy steps: the action applied at step t is the one the policy computed
    at step t-K; before that, zero offsets (hold position). (EnvConfig.action_delay (K, K).)"""
    obs_noise: float = 0.0
    """Standard deviation of Gaussian noise on the relative position (m) and velocity (m/s)
    observations, drawn anew every policy step; the task command stays exact.
    (EnvConfig.obs_noise_pos and obs_noise_vel (SIGMA, SIGMA).)"""
    video: str | None = None
    """Render the first episode of each task into this MP4 (camera 'follow', tracking the
    UGV). MUJOCO_GL picks the OpenGL backend; unset: egl on a GPU machine, osmesa on a CPU."""
    video_width: int = 640
    """Video frame width, pixels (even)."""
    video_height: int = 480
    """Video frame height, pixels (even)."""
    compile_cache: str = "~/.cache/mjx_landing/jax"
    """JAX persistent compilation cache ('' to disable): a repeated evaluation skips XLA."""


class EvalInputError(ValueError):
    """Bad evaluation input; the message is one line for the user."""


def parse_tasks(text: str | None) -> list[tuple[float, float]]:
    """Parses "v,w;v,w"; None gives the training tasks plus the unseen task."""
    if text is None:
        return [*C.TRAINING_TASKS, C.UNSEEN_TASK]
    tasks = []
    for item in text.split(";"):
        if not item.strip():
            continue
        parts = item.split(",")
        try:
            v, w = (float(x) for x in parts)
        except ValueError:
            raise EvalInputError(
                f"malformed task {item.strip()!r} in --tasks: expected \"speed,turn_rate;...\""
            ) from None
        if not (math.isfinite(v) and math.isfinite(w)):
            raise EvalInputError(f"task {item.strip()!r} in --tasks is not finite")
        tasks.append((v, w))
    if not tasks:
        raise EvalInputError("--tasks holds no task: expected \"speed,turn_rate;...\"")
    return tasks


DEFAULT_GRID = "0:0.4:9,-1:1:9"


def parse_grid(text: str) -> tuple[list[float], list[float]]:
    """Parses "V0:V1:N,W0:W1:M" (or "default") into the speeds and the turn rates."""
    if text.strip() == "default":
        text = DEFAULT_GRID
    axes = text.split(",")
    usage = f"--grid {text!r}: expected \"V0:V1:N,W0:W1:M\" (e.g. {DEFAULT_GRID}) or \"default\""
    if len(axes) != 2:
        raise EvalInputError(usage)
    out = []
    for axis in axes:
        parts = axis.split(":")
        try:
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise EvalInputError(usage) from None
        if len(parts) != 3 or n < 1 or not (math.isfinite(lo) and math.isfinite(hi)):
            raise EvalInputError(usage)
        out.append([float(x) for x in np.linspace(lo, hi, n)])
    return out[0], out[1]


def parse_range(text: str | None, flag: str, default: tuple[float, float]) -> tuple[float, float]:
    """ "X" -> (X, X); "X0:X1" -> (X0, X1); None -> ``default`` (low, high)."""
    if text is None:
        return tuple(float(x) for x in default)
    parts = text.split(":")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(math.isfinite(v) for v in values):
        raise EvalInputError(f"{flag} {text!r}: expected a number or a range \"LOW:HIGH\"")
    lo, hi = values[0], values[-1]
    if lo > hi:
        raise EvalInputError(f"{flag} {text!r}: the range's low end is above its high end")
    return (lo, hi)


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


def rollout(env: LandingEnv, act, tasks, keys, domains=None, record_qpos: bool = False):
    """Runs one episode per (task, key) to its end; returns (drone0, records, qpos0).

    tasks (B, 2), keys (B, key); ``domains``: a batched ``randomize.Domain`` (B, ...) to
    run the episodes with, or None: each drawn by ``env.reset_with_task`` from the key.
    Records have a leading time axis (T, B, ...): ``policy_action`` is what the policy
    computed from its (possibly noisy) observation, ``action`` what was applied (the
    delay line's output), ``command`` the UGV's command; ``qpos`` (the full state after
    each step) only with ``record_qpos``. drone0 (B, 3) and qpos0 (B, nq) are the start
    states.
    """
    def one(task, key, domain):
        state = env.reset_with_task(key, task, domain)

        def step(carry, _):
            state, done = carry
            computed = act(state.obs)
            nxt = env.step(state, computed)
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
            if record_qpos:
                record["qpos"] = data.qpos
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


def make_rollout_fn(env: LandingEnv, policy: inference.NumpyPolicy, record_qpos: bool = False,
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
    run = jax.jit(lambda t, k, d: rollout(env, jax_policy(policy), t, k, d, record_qpos=record_qpos))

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


def plot_trajectories(path: pathlib.Path, tasks, drone0, records, episodes: int, dt: float) -> list[pathlib.Path]:
    """Top-view trajectories (paper Fig. 5): the first episode of each task, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.mkdir(parents=True, exist_ok=True)
    n = len(tasks)
    rows = math.ceil(n / 5)
    cols = math.ceil(n / rows)  # at most 5 a row, rows filled evenly (6 panels: 2 x 3)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for i, (v, w) in enumerate(tasks):
        ax = axes[i // cols][i % cols]
        b = i * episodes
        act = records["active"][:, b]
        steps = int(act.sum())
        drone = np.concatenate([drone0[b][None], records["drone"][:steps, b]])
        ugv = records["ugv"][:steps, b]
        ax.plot(ugv[:, 0], ugv[:, 1], "-", color="tab:red", lw=1, label="UGV")
        ax.plot(ugv[::15, 0], ugv[::15, 1], "o", color="tab:red", ms=4, mfc="none")
        ax.plot(drone[:, 0], drone[:, 1], "-", color="tab:blue", lw=1, label="drone")
        ax.plot(drone[::5, 0], drone[::5, 1], "o", color="tab:blue", ms=3, mfc="none")
        landed = records["landed"][:, b].sum() > 0
        travelled = float(np.sum(np.linalg.norm(np.diff(ugv[:, :2], axis=0), axis=1))) if steps > 1 else 0.0
        ax.set_title(f"v={v:.2f} m/s, w={w:+.2f} rad/s\n"
                     f"{'landed' if landed else 'not landed'} after {steps * dt:.1f} s, "
                     f"UGV moved {travelled:.2f} m", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle("Top view: UGV (red, marked every 15 policy steps), drone (blue, every 5)")
    fig.tight_layout()
    out = path / "trajectories.png"
    files.atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)
    return [out]


def draw_success_grid(fig, ax, speeds, turn_rates, success, training_box, training_tasks,
                      unseen_task, title: str) -> None:
    """Success heatmap over (turn rate, speed) into ``ax``: success (n_speeds, n_turn_rates)
    in %, the training range dashed (``training_box`` ((v0, v1), (w0, w1)); None: the box
    around ``training_tasks``), the training tasks and the unseen task marked."""
    import matplotlib

    success = np.asarray(success, dtype=float)

    def edges(x):
        x = np.asarray(x, dtype=float)
        if len(x) == 1:
            half = 0.25 * abs(x[0]) or 0.05
            return np.array([x[0] - half, x[0] + half])
        mid = (x[1:] + x[:-1]) / 2
        return np.concatenate([[2 * x[0] - mid[0]], mid, [2 * x[-1] - mid[-1]]])

    mesh = ax.pcolormesh(edges(turn_rates), edges(speeds), success, vmin=0, vmax=100, cmap="viridis")
    for i, v in enumerate(speeds):
        for j, w in enumerate(turn_rates):
            ax.text(w, v, f"{success[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if success[i, j] < 60 else "black")
    tv = [t[0] for t in training_tasks]
    tw = [t[1] for t in training_tasks]
    (v0, v1), (w0, w1) = training_box if training_box is not None else ((min(tv), max(tv)), (min(tw), max(tw)))
    ax.add_patch(matplotlib.patches.Rectangle((w0, v0), w1 - w0, v1 - v0, fill=False, ec="red", lw=1.5,
                                              ls="--", label="training range"))
    if training_box is None:
        ax.plot(tw, tv, "r+", ms=6, label="training tasks")
    ax.plot([unseen_task[1]], [unseen_task[0]], "rx", ms=6, label="unseen task")
    ax.set_xlabel("UGV turn rate ω (rad/s)")
    ax.set_ylabel("UGV speed v (m/s)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(mesh, ax=ax, label="success %")


def plot_grid(path: pathlib.Path, speeds, turn_rates, success, training_tasks, unseen_task,
              title: str) -> pathlib.Path:
    """Success heatmap over (turn rate, speed): success (n_speeds, n_turn_rates) in %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6.0, 2.5 + 0.6 * len(turn_rates)), max(4.5, 2.0 + 0.45 * len(speeds))))
    draw_success_grid(fig, ax, speeds, turn_rates, success, None, training_tasks, unseen_task, title)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    files.atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)
    return path


def enable_compile_cache(path: str) -> None:
    """As ``training.enable_compile_cache``, without importing Brax's trainer."""
    if path:
        jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(path).expanduser()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


DEFAULT_EPISODES = 32


def check_flags(cfg: EvalConfig) -> None:
    """EvalInputError for flag values no evaluation can run with (before anything loads)."""
    if cfg.episodes is not None and cfg.episodes <= 0:
        raise EvalInputError(f"--episodes must be positive, got {cfg.episodes}")
    if cfg.action_delay < 0:
        raise EvalInputError(f"--action-delay must be 0 or more policy steps, got {cfg.action_delay}")
    if not (math.isfinite(cfg.obs_noise) and cfg.obs_noise >= 0):
        raise EvalInputError(f"--obs-noise must be a standard deviation >= 0, got {cfg.obs_noise}")
    if cfg.episode_length is not None and cfg.episode_length <= 0:
        raise EvalInputError(f"--episode-length must be positive, got {cfg.episode_length}")
    if cfg.video and (cfg.video_width < 16 or cfg.video_height < 16 or cfg.video_width % 2 or cfg.video_height % 2):
        raise EvalInputError("--video-width and --video-height must be even and at least 16 pixels")
    if cfg.grid is not None and cfg.tasks is not None and cfg.suite is None:
        raise EvalInputError("--grid and --tasks exclude each other")
    if cfg.conditions is not None and cfg.suite is None:
        raise EvalInputError("--conditions selects conditions of a --suite: give --suite too")


def nominal_env_config(cfg: EvalConfig, policy: inference.NumpyPolicy) -> EnvConfig:
    """The policy's environment under nominal conditions (``randomize.nominal``), with
    ``--episode-length`` if given."""
    env_cfg = randomize.nominal(env_config_of(policy))
    if cfg.episode_length is not None:
        env_cfg = dataclasses.replace(env_cfg, episode_length=cfg.episode_length)
    return env_cfg


def flag_overrides(cfg: EvalConfig, env_cfg: EnvConfig) -> dict:
    """The EnvConfig fields the single-condition flags set: start ranges, latency, noise."""
    out = {}
    for name in ("start_radius", "start_elevation", "start_azimuth"):
        text = getattr(cfg, name)
        if text is not None:
            out[name] = parse_range(text, f"--{name.replace('_', '-')}", getattr(env_cfg, name))
    if cfg.action_delay:
        out["action_delay"] = (cfg.action_delay, cfg.action_delay)
    if cfg.obs_noise:
        out["obs_noise_pos"] = out["obs_noise_vel"] = (cfg.obs_noise, cfg.obs_noise)
    return out


def configured(env_cfg: EnvConfig, overrides: dict) -> EnvConfig:
    """``env_cfg`` with ``overrides``; EvalInputError (one line) for ranges it cannot draw."""
    out = dataclasses.replace(env_cfg, **overrides)
    try:
        check_ranges(out)
    except ValueError as e:
        raise EvalInputError(str(e)) from None
    return out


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
    env_cfg = configured(env_cfg, flag_overrides(cfg, env_cfg))
    env = LandingEnv(env_cfg)
    task_arr = jnp.repeat(jnp.asarray(tasks, dtype=jnp.float32), cfg.episodes, axis=0)
    n = task_arr.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), n)
    conditions = {
        "episode_length": env_cfg.episode_length,
        "start_radius_m": list(env_cfg.start_radius), "start_elevation_rad": list(env_cfg.start_elevation),
        "start_azimuth_rad": list(env_cfg.start_azimuth), "start_deviation_m": env_cfg.start_deviation,
        "action_delay_steps": cfg.action_delay, "obs_noise_std": cfg.obs_noise,
    }
    print(f"evaluating {policy.metadata.get('env_steps', '?')}-step policy {cfg.policy} on "
          f"{len(tasks)} tasks x {cfg.episodes} episodes, action delay {cfg.action_delay} steps, "
          f"observation noise {cfg.obs_noise} (compiling...)", file=stream, flush=True)
    chunk = compat.cpu_lapack_chunk(n, jax.default_backend())
    if chunk:
        print(f"jax {jax.__version__} on a CPU: running the episodes {chunk} at a time (larger "
              "batches can deadlock its LAPACK; see the README's troubleshooting)", file=stream, flush=True)
    enable_compile_cache(cfg.compile_cache)
    run = make_rollout_fn(env, policy, record_qpos=bool(cfg.video), chunk=chunk,
                          on_chunk=ChunkProgress(stream, chunk) if chunk else None)
    drone0, records, qpos0 = run(task_arr, keys)
    records = jax.tree.map(np.asarray, records)
    rows = summarise(tasks, records, cfg.episodes)
    print(format_table(rows), file=stream, flush=True)
    base = {"policy": str(cfg.policy), "episodes_per_task": cfg.episodes, "seed": cfg.seed,
            "device": jax.devices()[0].device_kind, "conditions": conditions}
    if cfg.json:
        files.write_json(pathlib.Path(cfg.json), {**base, "tasks": rows})
        print(f"wrote {cfg.json}", file=stream)
    if cfg.grid is not None:
        success = np.array([r["success_pct"] for r in rows]).reshape(len(speeds), len(turn_rates))
        out = pathlib.Path(cfg.grid_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        grid_json = out.with_name(out.name + ".json")
        files.write_json(grid_json, {**base, "speeds_mps": speeds, "turn_rates_radps": turn_rates,
                                "success_pct": success.tolist(),
                                "training_tasks": [list(t) for t in env_cfg.tasks], "tasks": rows})
        title = (f"landing success, {cfg.episodes} episode(s) per cell\n"
                 f"action delay {cfg.action_delay} steps, observation noise {cfg.obs_noise}")
        png = plot_grid(out.with_name(out.name + ".png"), speeds, turn_rates, success, env_cfg.tasks,
                        C.UNSEEN_TASK, title)
        print("success % by speed (rows, m/s) and turn rate (columns, rad/s):", file=stream)
        print("        " + " ".join(f"{w:+6.2f}" for w in turn_rates), file=stream)
        for v, row in zip(speeds, success):
            print(f"{v:6.3f}  " + " ".join(f"{x:6.1f}" for x in row), file=stream)
        print(f"wrote {png} and {grid_json}", file=stream)
    if cfg.plots:
        for p in plot_trajectories(pathlib.Path(cfg.plots), tasks, np.asarray(drone0), records, cfg.episodes, env.dt):
            print(f"wrote {p}", file=stream)
    if cfg.video:
        write_video(cfg, env, tasks, records, np.asarray(qpos0), stream)
    return rows


def write_video(cfg: EvalConfig, env: LandingEnv, tasks, records, qpos0, stream) -> int:
    """Renders the first episode of each task from the recorded qpos into ``cfg.video``."""
    from mjx_landing import models, video

    episodes = []
    for i, (v, w) in enumerate(tasks):
        b = i * cfg.episodes
        steps = int(records["active"][:, b].sum())
        extra = []
        if cfg.action_delay:
            extra.append(f"delay {cfg.action_delay}")
        if cfg.obs_noise:
            extra.append(f"noise {cfg.obs_noise:g}")
        title = f"task v={v:.2f} m/s, w={w:+.2f} rad/s" + (f" ({', '.join(extra)})" if extra else "")
        episodes.append({"qpos": np.concatenate([qpos0[b][None], records["qpos"][:steps, b]]),
                         "title": title, "outcome": video.outcome(records, b)})
    path = pathlib.Path(cfg.video)
    path.parent.mkdir(parents=True, exist_ok=True)
    print(f"rendering {len(episodes)} episode(s) with MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}...",
          file=stream, flush=True)
    frames = video.render(path, models.load_model(env.config.physics_dt), env.physics.ids.drone_qpos,
                          episodes, env.dt, cfg.video_width, cfg.video_height)
    print(f"wrote {path} ({frames} frames, {frames * env.dt:.1f} s)", file=stream)
    return frames
