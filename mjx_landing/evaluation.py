"""Batched evaluation of an exported ``policy.npz``: per-task table, JSON and plots.

``evaluate(cfg)`` runs the deterministic policy (the Gaussian's mean) on every task for
``cfg.episodes`` episodes with random start deviations, all environments in one batch.
It answers the next questions too: a (speed, turn rate) grid with a success heatmap
(``--grid``), other start poses (``--start-radius/-elevation/-azimuth``), action latency
(``--action-delay``), observation noise (``--obs-noise``) and a video (``--video``).
"""

import dataclasses
import json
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
from mjx_landing import compat, export, inference
from mjx_landing.config import EnvConfig, env_kwargs_from_json
from mjx_landing.env import OBSERVATION_NAMES, LandingEnv


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluation of an exported policy."""

    policy: str = "policies/landing.npz"
    """Path of the policy.npz to evaluate."""
    episodes: int = 32
    """Episodes per task, each with its own random start deviation."""
    tasks: str | None = None
    """Tasks as "v,w;v,w" (m/s, rad/s); default: the 9 training tasks and the unseen one."""
    seed: int = 0
    """PRNG seed of the start deviations."""
    json: str | None = None
    """Write the per-task results to this JSON file."""
    plots: str | None = None
    """Write top-view trajectory plots (paper Fig. 5) into this folder."""
    episode_length: int | None = None
    """Policy steps per episode (T_max); default: the policy's training value."""
    grid: str | None = None
    """Evaluate a grid of tasks instead of --tasks: "V0:V1:N,W0:W1:M" is N speeds from V0 to
    V1 m/s by M turn rates from W0 to W1 rad/s; "default" is 0:0.4:9,-1:1:9 (training covers
    0.1-0.3 m/s, +-0.785 rad/s). Writes a success heatmap and its data (--grid-out)."""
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
    at step t-K; before that, zero offsets (hold position)."""
    obs_noise: float = 0.0
    """Standard deviation of Gaussian noise on the relative position (m) and velocity (m/s)
    observations, drawn anew every policy step; the task command stays exact."""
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


def parse_range(text: str | None, flag: str, default: float) -> tuple[float, float]:
    """ "X" -> (X, X); "X0:X1" -> (X0, X1); None -> (default, default)."""
    if text is None:
        return (float(default), float(default))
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


def _direction(elevation, azimuth):
    return jnp.stack([jnp.cos(elevation) * jnp.cos(azimuth), jnp.cos(elevation) * jnp.sin(azimuth),
                      jnp.sin(elevation)])


class StartRangeEnv(LandingEnv):
    """LandingEnv whose start radius, elevation and azimuth are drawn uniformly from ranges
    per episode (then the start deviation is added, as in training)."""

    def __init__(self, config: EnvConfig, radius, elevation, azimuth):
        super().__init__(config)
        c = self.config
        self._centre = self._nominal_start - c.start_radius * _direction(c.start_elevation, c.start_azimuth)
        self._ranges = jnp.asarray([radius, elevation, azimuth], dtype=jnp.float32)  # (3, 2)

    def start_position(self, key: jax.Array) -> jax.Array:
        key_pose, key_dev = jax.random.split(key)
        r, el, az = jax.random.uniform(key_pose, (3,), minval=self._ranges[:, 0], maxval=self._ranges[:, 1])
        dev = self.config.start_deviation
        return self._centre + r * _direction(el, az) + jax.random.uniform(key_dev, (3,), minval=-dev, maxval=dev)


def delayed(buffer, computed, delay):
    """One step of the action-delay line: pushes ``computed`` (A,) into ``buffer``
    (K_max + 1, A; the last row is the newest) and returns (the action computed ``delay``
    steps ago -- zeros before any was -- and the new buffer). ``delay`` <= K_max may be traced."""
    buffer = jnp.concatenate([buffer[1:], computed[None]])
    return buffer[buffer.shape[0] - 1 - delay], buffer


def jax_policy(policy: inference.NumpyPolicy):
    """The npz policy as a jittable function obs (..., 8) -> action (..., 3) in [-1, 1]."""
    mean, std = jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_std)
    weights = [jnp.asarray(w) for w in policy.weights]
    biases = [jnp.asarray(b) for b in policy.biases]
    act = {"relu": jax.nn.relu, "tanh": jnp.tanh, "swish": jax.nn.swish}[policy.metadata["activation"]]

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


def rollout(env: LandingEnv, act, tasks, keys, delays=None, noise=None, max_delay: int = 0,
            record_qpos: bool = False):
    """Runs one episode per (task, key) to its end; returns (drone0, records, qpos0).

    tasks (B, 2), keys (B, key); ``delays`` (B,) int policy steps of action latency (each
    <= the static ``max_delay``; default 0) and ``noise`` (B,) observation-noise standard
    deviations (default 0). Records have a leading time axis (T, B, ...): ``policy_action``
    is what the policy computed from the (noisy) observation, ``action`` what was applied;
    ``qpos`` (the full state after each step) only with ``record_qpos``. drone0 (B, 3) and
    qpos0 (B, nq) are the start states.
    """
    batch = tasks.shape[0]
    delays = jnp.zeros((batch,), jnp.int32) if delays is None else jnp.asarray(delays, jnp.int32)
    noise = jnp.zeros((batch,), jnp.float32) if noise is None else jnp.asarray(noise, jnp.float32)

    def one(task, key, delay, sigma):
        state = env.reset_with_task(key, task)
        buffer = jnp.zeros((max_delay + 1, env.action_size))

        def step(carry, _):
            state, done, buffer, key = carry
            key, key_noise = jax.random.split(key)
            obs = state.obs.at[:6].add(sigma * jax.random.normal(key_noise, (6,)))
            computed = act(obs)
            action, buffer = delayed(buffer, computed, delay)
            nxt = env.step(state, action)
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
                   for k in ("landed", "collided", "out_of_bounds", "nonfinite",
                             "time_to_land", "touchdown_offset")},
                "reward": jnp.where(done, 0.0, nxt.reward),
                "policy_action": computed,
                "action": action,
            }
            if record_qpos:
                record["qpos"] = data.qpos
            return (nxt, done | (nxt.done > 0), buffer, key), record

        drone0, *_ = P.drone_pose(env.physics, state.pipeline_state)
        carry = (state, jnp.array(False), buffer, jax.random.fold_in(key, 1))
        _, records = jax.lax.scan(step, carry, None, length=env.config.episode_length)
        return drone0, records, state.pipeline_state.qpos

    drone0, records, qpos0 = jax.vmap(one)(tasks, keys, delays, noise)
    return drone0, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), records), qpos0


def make_rollout_fn(env: LandingEnv, policy: inference.NumpyPolicy, max_delay: int = 0,
                    record_qpos: bool = False, chunk: int | None = None, on_chunk=None):
    """The jitted ``rollout`` of ``policy`` in ``env``: (tasks, keys, delays, noise) ->
    (drone0, records, qpos0), at full float32 matmul precision (as the numpy policy).

    ``chunk``: run at most this many episodes at once (the last chunk padded, so one
    program serves all) and join the results; None: the whole batch at once.
    ``on_chunk(done, total)``: called once each chunk has finished (episodes so far, all).
    """
    run = jax.jit(lambda t, k, d, s: rollout(env, jax_policy(policy), t, k, d, s,
                                             max_delay=max_delay, record_qpos=record_qpos))

    def whole(*inputs):
        with jax.default_matmul_precision("highest"):
            return run(*inputs)

    def call(tasks, keys, delays, noise):
        n = tasks.shape[0]
        if chunk is None or n <= chunk:
            return whole(tasks, keys, delays, noise)
        pad = -n % chunk
        inputs = [jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) for x in (tasks, keys, delays, noise)]
        parts = []
        for i in range(0, n + pad, chunk):
            parts.append(whole(*(x[i:i + chunk] for x in inputs)))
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


def plot_trajectories(path: pathlib.Path, tasks, drone0, records, episodes: int) -> list[pathlib.Path]:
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
                     f"{'landed' if landed else 'not landed'} after {steps * 0.2:.1f} s, "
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
    export.atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)
    return [out]


def plot_grid(path: pathlib.Path, speeds, turn_rates, success, training_tasks, unseen_task,
              title: str) -> pathlib.Path:
    """Success heatmap over (turn rate, speed): success (n_speeds, n_turn_rates) in %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    success = np.asarray(success, dtype=float)
    fig, ax = plt.subplots(figsize=(max(6.0, 2.5 + 0.6 * len(turn_rates)), max(4.5, 2.0 + 0.45 * len(speeds))))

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
    ax.add_patch(matplotlib.patches.Rectangle((min(tw), min(tv)), max(tw) - min(tw), max(tv) - min(tv),
                                              fill=False, ec="red", lw=1.5, ls="--", label="training range"))
    ax.plot(tw, tv, "r+", ms=6, label="training tasks")
    ax.plot([unseen_task[1]], [unseen_task[0]], "rx", ms=6, label="unseen task")
    ax.set_xlabel("UGV turn rate ω (rad/s)")
    ax.set_ylabel("UGV speed v (m/s)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(mesh, ax=ax, label="success %")
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    export.atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)
    return path


def _write_json(path: pathlib.Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    export.atomic_write(path, lambda f: f.write(json.dumps(payload, indent=2).encode()))


def evaluate(cfg: EvalConfig, stream=sys.stdout) -> list[dict]:
    """Loads the policy, runs every task, prints the table; writes JSON, plots, the grid
    heatmap and the video if asked."""
    if cfg.episodes <= 0:
        raise EvalInputError(f"--episodes must be positive, got {cfg.episodes}")
    if cfg.action_delay < 0:
        raise EvalInputError(f"--action-delay must be 0 or more policy steps, got {cfg.action_delay}")
    if not (math.isfinite(cfg.obs_noise) and cfg.obs_noise >= 0):
        raise EvalInputError(f"--obs-noise must be a standard deviation >= 0, got {cfg.obs_noise}")
    if cfg.episode_length is not None and cfg.episode_length <= 0:
        raise EvalInputError(f"--episode-length must be positive, got {cfg.episode_length}")
    if cfg.video and (cfg.video_width < 16 or cfg.video_height < 16 or cfg.video_width % 2 or cfg.video_height % 2):
        raise EvalInputError("--video-width and --video-height must be even and at least 16 pixels")
    if cfg.grid is not None and cfg.tasks is not None:
        raise EvalInputError("--grid and --tasks exclude each other")
    if cfg.grid is not None:
        speeds, turn_rates = parse_grid(cfg.grid)
        tasks = [(v, w) for v in speeds for w in turn_rates]
    else:
        tasks = parse_tasks(cfg.tasks)
    policy = inference.load_policy(cfg.policy, expected_observation_size=len(OBSERVATION_NAMES))
    env_cfg = env_config_of(policy)
    if cfg.episode_length is not None:
        env_cfg = dataclasses.replace(env_cfg, episode_length=cfg.episode_length)
    ranges = [parse_range(cfg.start_radius, "--start-radius", env_cfg.start_radius),
              parse_range(cfg.start_elevation, "--start-elevation", env_cfg.start_elevation),
              parse_range(cfg.start_azimuth, "--start-azimuth", env_cfg.start_azimuth)]
    if ranges[0][0] <= 0:
        raise EvalInputError("--start-radius must be positive")
    if not all(-math.pi / 2 <= e <= math.pi / 2 for e in ranges[1]):
        raise EvalInputError("--start-elevation must lie within [-pi/2, pi/2] rad")
    custom_start = any(x is not None for x in (cfg.start_radius, cfg.start_elevation, cfg.start_azimuth))
    env = StartRangeEnv(env_cfg, *ranges) if custom_start else LandingEnv(env_cfg)
    task_arr = jnp.repeat(jnp.asarray(tasks, dtype=jnp.float32), cfg.episodes, axis=0)
    n = task_arr.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), n)
    delays = jnp.full((n,), cfg.action_delay, jnp.int32)
    noise = jnp.full((n,), cfg.obs_noise, jnp.float32)
    conditions = {
        "episode_length": env_cfg.episode_length,
        "start_radius_m": list(ranges[0]), "start_elevation_rad": list(ranges[1]),
        "start_azimuth_rad": list(ranges[2]), "start_deviation_m": env_cfg.start_deviation,
        "action_delay_steps": cfg.action_delay, "obs_noise_std": cfg.obs_noise,
    }
    print(f"evaluating {policy.metadata.get('env_steps', '?')}-step policy {cfg.policy} on "
          f"{len(tasks)} tasks x {cfg.episodes} episodes, action delay {cfg.action_delay} steps, "
          f"observation noise {cfg.obs_noise} (compiling...)", file=stream, flush=True)
    chunk = compat.cpu_lapack_chunk(n, jax.default_backend())
    if chunk:
        print(f"jax {jax.__version__} on a CPU: running the episodes {chunk} at a time (larger "
              "batches can deadlock its LAPACK; see the README's troubleshooting)", file=stream, flush=True)
    if cfg.compile_cache:  # as training.enable_compile_cache, without importing Brax's trainer
        jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(cfg.compile_cache).expanduser()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    run = make_rollout_fn(env, policy, cfg.action_delay, record_qpos=bool(cfg.video), chunk=chunk,
                          on_chunk=ChunkProgress(stream, chunk) if chunk else None)
    drone0, records, qpos0 = run(task_arr, keys, delays, noise)
    records = jax.tree.map(np.asarray, records)
    rows = summarise(tasks, records, cfg.episodes)
    print(format_table(rows), file=stream, flush=True)
    base = {"policy": str(cfg.policy), "episodes_per_task": cfg.episodes, "seed": cfg.seed,
            "device": jax.devices()[0].device_kind, "conditions": conditions}
    if cfg.json:
        _write_json(pathlib.Path(cfg.json), {**base, "tasks": rows})
        print(f"wrote {cfg.json}", file=stream)
    if cfg.grid is not None:
        success = np.array([r["success_pct"] for r in rows]).reshape(len(speeds), len(turn_rates))
        out = pathlib.Path(cfg.grid_out)
        out.parent.mkdir(parents=True, exist_ok=True)
        grid_json = out.with_name(out.name + ".json")
        _write_json(grid_json, {**base, "speeds_mps": speeds, "turn_rates_radps": turn_rates,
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
        for p in plot_trajectories(pathlib.Path(cfg.plots), tasks, np.asarray(drone0), records, cfg.episodes):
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
