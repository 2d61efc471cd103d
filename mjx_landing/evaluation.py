"""Batched evaluation of an exported ``policy.npz``: per-task table, JSON and plots.

``evaluate(cfg)`` runs the deterministic policy (the Gaussian's mean) on every task for
``cfg.episodes`` episodes with random start deviations, all environments in one batch.
"""

import dataclasses
import json
import math
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_landing import constants as C
from mjx_landing import physics as P
from mjx_landing import export, inference
from mjx_landing.config import EnvConfig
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
    stored = dict(policy.metadata.get("env_config", {}))
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    stored = {k: v for k, v in stored.items() if k in fields}
    if "tasks" in stored:
        stored["tasks"] = tuple(tuple(t) for t in stored["tasks"])
    return EnvConfig(**stored)


def rollout(env: LandingEnv, act, tasks, keys):
    """Runs one episode per (task, key) to its end; returns per-step records.

    tasks (B, 2), keys (B, key). Records have a leading time axis (T, B, ...).
    """
    def one(task, key):
        state = env.reset_with_task(key, task)

        def step(carry, _):
            state, done = carry
            nxt = env.step(state, act(state.obs))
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
                **{k: nxt.metrics[k] for k in ("landed", "collided", "out_of_bounds", "nonfinite",
                                               "time_to_land", "touchdown_offset")},
                "reward": jnp.where(done, 0.0, nxt.reward),
            }
            return (nxt, done | (nxt.done > 0)), record

        drone0, *_ = P.drone_pose(env.physics, state.pipeline_state)
        _, records = jax.lax.scan(step, (state, jnp.array(False)), None,
                                  length=env.config.episode_length)
        return drone0, records

    drone0, records = jax.vmap(one)(tasks, keys)
    return drone0, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), records)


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
    cols = min(n, 5)
    rows = math.ceil(n / cols)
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
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return [out]


def evaluate(cfg: EvalConfig, stream=sys.stdout) -> list[dict]:
    """Loads the policy, runs every task, prints the table; writes JSON/plots if asked."""
    if cfg.episodes <= 0:
        raise EvalInputError(f"--episodes must be positive, got {cfg.episodes}")
    tasks = parse_tasks(cfg.tasks)
    policy = inference.load_policy(cfg.policy, expected_observation_size=len(OBSERVATION_NAMES))
    env = LandingEnv(env_config_of(policy))
    task_arr = jnp.repeat(jnp.asarray(tasks, dtype=jnp.float32), cfg.episodes, axis=0)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), task_arr.shape[0])
    print(f"evaluating {policy.metadata.get('env_steps', '?')}-step policy {cfg.policy} on "
          f"{len(tasks)} tasks x {cfg.episodes} episodes (compiling...)", file=stream, flush=True)
    with jax.default_matmul_precision("highest"):
        drone0, records = jax.jit(lambda t, k: rollout(env, jax_policy(policy), t, k))(task_arr, keys)
    records = jax.tree.map(np.asarray, records)
    rows = summarise(tasks, records, cfg.episodes)
    print(format_table(rows), file=stream, flush=True)
    if cfg.json:
        pathlib.Path(cfg.json).parent.mkdir(parents=True, exist_ok=True)
        payload = {"policy": str(cfg.policy), "episodes_per_task": cfg.episodes, "seed": cfg.seed,
                   "device": jax.devices()[0].device_kind, "tasks": rows}
        export.atomic_write(pathlib.Path(cfg.json),
                            lambda f: f.write(json.dumps(payload, indent=2).encode()))
        print(f"wrote {cfg.json}", file=stream)
    if cfg.plots:
        for p in plot_trajectories(pathlib.Path(cfg.plots), tasks, np.asarray(drone0), records, cfg.episodes):
            print(f"wrote {p}", file=stream)
    return rows
