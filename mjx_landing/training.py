"""Brax PPO training of the landing policy: ``train(cfg)`` is the whole job.

The run folder gets ``config.json``, ``metrics.jsonl`` (one JSON line per evaluation),
``policy.npz`` (after every evaluation, written atomically) and Brax checkpoints.
"""

import dataclasses
import functools
import json
import math
import os
import pathlib
import sys
import time

import jax
import numpy as np
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from mjx_landing import compat, export
from mjx_landing import constants as C
from mjx_landing import env as landing_env
from mjx_landing import wrappers
from mjx_landing.config import TrainConfig


class ConfigError(ValueError):
    """A configuration a run cannot start with; its message is one line for the user."""


@dataclasses.dataclass
class TrainResult:
    run_dir: pathlib.Path
    params: tuple  # (normalizer, policy, value) as Brax returns them
    make_policy: object
    metrics: dict
    steps: int


def resolve_env_config(cfg: TrainConfig):
    """The environment config with the shaping discount tied to PPO's when unset."""
    if cfg.env.shaping_discount is None:
        return dataclasses.replace(cfg.env, shaping_discount=cfg.ppo.discounting)
    return cfg.env


def device_count(cfg: TrainConfig) -> int:
    local = jax.local_device_count()
    if cfg.devices is None:
        return local * jax.process_count()
    return min(cfg.devices, local) * jax.process_count()


def validate(cfg: TrainConfig) -> None:
    """Raises ConfigError for settings Brax would reject with an assertion or worse."""
    p = cfg.ppo
    for name in ("num_envs", "num_timesteps", "unroll_length", "batch_size", "num_minibatches",
                 "num_updates_per_batch", "num_eval_envs"):
        if getattr(p, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be positive, got {getattr(p, name)}")
    if p.num_evals < 1:
        raise ConfigError(f"--num-evals must be at least 1, got {p.num_evals}")
    if cfg.devices is not None and cfg.devices < 1:
        raise ConfigError(f"--devices must be at least 1, got {cfg.devices}")
    if cfg.devices is not None and cfg.devices > jax.local_device_count():
        raise ConfigError(
            f"--devices {cfg.devices} asked for, but only {jax.local_device_count()} "
            f"{jax.default_backend()} device(s) are visible"
        )
    n_dev = device_count(cfg)
    if p.num_envs % n_dev:
        raise ConfigError(f"--num-envs {p.num_envs} does not divide evenly over {n_dev} devices")
    if (p.batch_size * p.num_minibatches) % p.num_envs:
        raise ConfigError(
            f"--batch-size x --num-minibatches ({p.batch_size} x {p.num_minibatches}) "
            f"must be a multiple of --num-envs {p.num_envs}"
        )
    if p.activation not in ("relu", "tanh", "swish"):
        raise ConfigError(f"--activation must be relu, tanh or swish, got {p.activation!r}")
    if cfg.env.episode_length <= 0:
        raise ConfigError(f"--episode-length must be positive, got {cfg.env.episode_length}")


def prepare_run_dir(out: str) -> pathlib.Path:
    """Creates the run folder and proves it writable, or raises ConfigError."""
    run_dir = pathlib.Path(out).expanduser()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"cannot write to output folder {run_dir}: {e.strerror or e}") from None
    return run_dir


def enable_compile_cache(path: str) -> None:
    """Turns on JAX's persistent compilation cache (compile time dominates small runs)."""
    if path:
        jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(path).expanduser()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def network_factory(cfg: TrainConfig):
    activation = {"relu": jax.nn.relu, "tanh": jax.nn.tanh, "swish": jax.nn.swish}[cfg.ppo.activation]
    return functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=cfg.ppo.hidden_sizes,
        value_hidden_layer_sizes=cfg.ppo.hidden_sizes,
        activation=activation,
    )


def library_versions() -> dict[str, str]:
    from importlib import metadata

    names = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy")
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def policy_metadata(cfg: TrainConfig, env) -> dict:
    return {
        "observation_names": list(landing_env.OBSERVATION_NAMES),
        "observation_size": env.observation_size,
        "action_names": list(landing_env.ACTION_NAMES),
        "action_size": env.action_size,
        "action_limit": env.config.action_limit,
        "action_unit": "m (position offset = action * action_limit)",
        "activation": cfg.ppo.activation,
        "hidden_sizes": list(cfg.ppo.hidden_sizes),
        "policy_interval_s": env.dt,
        "control_interval_s": env.config.control_dt,
        "training_tasks": [list(t) for t in env.config.tasks],
        "unseen_task": list(C.UNSEEN_TASK),
        "env_config": dataclasses.asdict(env.config),
        "versions": library_versions(),
    }


def _format_duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class RunLogger:
    """Progress lines on stdout and one JSON line per evaluation in metrics.jsonl."""

    def __init__(self, run_dir: pathlib.Path, total_steps: int, stream=sys.stdout):
        self.metrics_path = run_dir / "metrics.jsonl"
        self.total = total_steps
        self.stream = stream
        self.start = time.time()
        self.last_success = float("nan")
        self.compiled = False

    def say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def progress(self, step: int, metrics: dict) -> None:
        elapsed = time.time() - self.start
        if "eval/episode_landed" in metrics:
            self.last_success = float(metrics["eval/episode_landed"])
            self._append_jsonl(step, elapsed, metrics)
        if step > 0 and not self.compiled:
            self.compiled = True
            self.say(f"compiled and ran the first epoch in {elapsed:.1f} s")
        rate = float(metrics.get("training/sps", metrics.get("steps_per_second", 0.0)))
        frac = min(step / self.total, 1.0) if self.total else 1.0
        eta = (elapsed / frac - elapsed) if frac > 0 else float("nan")
        eta_txt = _format_duration(eta) if math.isfinite(eta) else "?"
        self.say(
            f"[{100 * frac:5.1f}%] step {step:,}/{self.total:,} | {rate:,.0f} steps/s | "
            f"elapsed {_format_duration(elapsed)} | ETA {eta_txt} | "
            f"success {100 * self.last_success:.1f}%"
        )

    def _append_jsonl(self, step: int, elapsed: float, metrics: dict) -> None:
        row = {"step": int(step), "elapsed_s": round(elapsed, 3)}
        row.update({k: float(np.asarray(v)) for k, v in metrics.items()})
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")


def _write_json(path: pathlib.Path, obj) -> None:
    export.atomic_write(path, lambda f: f.write(json.dumps(obj, indent=2).encode()))


def train(cfg: TrainConfig, stream=sys.stdout) -> TrainResult:
    """Runs Brax PPO on the landing env as ``cfg`` says and fills the run folder."""
    validate(cfg)
    run_dir = prepare_run_dir(cfg.out)
    enable_compile_cache(cfg.compile_cache)
    compat.install()

    env_cfg = resolve_env_config(cfg)
    env = landing_env.LandingEnv(env_cfg)
    cfg = dataclasses.replace(cfg, env=env_cfg)
    _write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    metrics_path = run_dir / "metrics.jsonl"
    if metrics_path.exists():
        metrics_path.unlink()
    logger = RunLogger(run_dir, cfg.ppo.num_timesteps, stream)
    meta = policy_metadata(cfg, env)
    policy_path = run_dir / "policy.npz"

    def save_policy(step, make_policy, params):
        export.save_policy(policy_path, params[0], params[1], {**meta, "env_steps": int(step)})

    p = cfg.ppo
    logger.say(
        f"training on {device_count(cfg)} {jax.default_backend()} device(s), {p.num_envs} envs, "
        f"{p.num_timesteps:,} steps; compiling (a minute or more on a CPU)..."
    )
    with jax.default_matmul_precision("highest"):
        make_policy, params, metrics = ppo.train(
            environment=env,
            num_timesteps=p.num_timesteps,
            max_devices_per_host=cfg.devices,
            wrap_env_fn=wrappers.wrap_for_training,
            episode_length=env_cfg.episode_length,
            num_envs=p.num_envs,
            unroll_length=p.unroll_length,
            batch_size=p.batch_size,
            num_minibatches=p.num_minibatches,
            num_updates_per_batch=p.num_updates_per_batch,
            learning_rate=p.learning_rate,
            entropy_cost=p.entropy_cost,
            discounting=p.discounting,
            gae_lambda=p.gae_lambda,
            clipping_epsilon=p.clipping_epsilon,
            reward_scaling=p.reward_scaling,
            max_grad_norm=p.max_grad_norm,
            normalize_observations=p.normalize_observations,
            network_factory=network_factory(cfg),
            seed=cfg.seed,
            num_evals=p.num_evals,
            num_eval_envs=p.num_eval_envs,
            deterministic_eval=True,
            progress_fn=logger.progress,
            policy_params_fn=save_policy,
        )
    steps = int(json.loads(metrics_path.read_text().splitlines()[-1])["step"]) if metrics_path.exists() else 0
    save_policy(steps, make_policy, params)
    logger.say(f"done: {steps:,} steps in {_format_duration(time.time() - logger.start)}; policy at {policy_path}")
    return TrainResult(run_dir, params, make_policy, metrics, steps)
