"""Validation of a training config: one-line errors for settings a run cannot start with
(the task's own settings are checked by ``task.config.check_ranges``)."""

import math

from mjx_landing import constants as C
from mjx_landing import runtime
from mjx_landing.policy.inference import ACTIVATIONS
from mjx_landing.task.config import check_ranges
from mjx_landing.training import stop_rule
from mjx_landing.training.config import EVAL_CONDITIONS, ConfigError, TrainConfig, num_eval_envs


def distributed_requested(cfg: TrainConfig) -> bool:
    """True when ``cfg`` asks for a multi-process run (jax.distributed.initialize)."""
    return bool(cfg.distributed or cfg.coordinator or cfg.num_processes is not None
                or cfg.process_id is not None)


def check_launch(cfg: TrainConfig) -> None:
    """ConfigError for multi-host settings that cannot work (needs no JAX backend)."""
    if cfg.coordinator is not None:
        host, sep, port = cfg.coordinator.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--coordinator must be HOST:PORT (process 0's address and a free "
                              f"port, e.g. 10.0.0.1:1234), got {cfg.coordinator!r}")
    if cfg.num_processes is not None and cfg.num_processes < 1:
        raise ConfigError(f"--num-processes must be at least 1, got {cfg.num_processes}")
    if cfg.process_id is not None and cfg.process_id < 0:
        raise ConfigError(f"--process-id must be 0 or more, got {cfg.process_id}")
    if (cfg.process_id is not None and cfg.num_processes is not None
            and cfg.process_id >= cfg.num_processes):
        raise ConfigError(f"--process-id {cfg.process_id} must be below --num-processes "
                          f"{cfg.num_processes} (ids run from 0)")
    if cfg.distributed:
        return  # JAX detects whatever is left unset
    launch = {"--coordinator": cfg.coordinator, "--num-processes": cfg.num_processes,
              "--process-id": cfg.process_id}
    missing = [flag for flag, value in launch.items() if value is None]
    if distributed_requested(cfg) and missing:
        given = [flag for flag in launch if flag not in missing]
        raise ConfigError(f"{' and '.join(given)} given without {' and '.join(missing)}: a "
                          "multi-host run needs all three (or --distributed to let JAX "
                          "detect the rest from the cluster)")


MAX_SEED = 2**32 - 1
"""Seeds run from 0 to this (a PRNG key holds 32 bits of it; larger ones would overflow)."""
MAX_COUNT = 2**31 - 1
"""Largest count of environments, steps per unroll, minibatches, episodes or devices."""
MAX_TIMESTEPS = 2**53
"""Largest --num-timesteps (exact as a float, far beyond any run)."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _check_counts(cfg: TrainConfig) -> None:
    p = cfg.ppo
    for name in ("num_envs", "unroll_length", "batch_size", "num_minibatches", "num_updates_per_batch"):
        if not 0 < getattr(p, name) <= MAX_COUNT:
            raise ConfigError(f"{_flag(name)} must be positive, got {getattr(p, name)}"
                              if getattr(p, name) <= 0 else f"{_flag(name)} must be at most {MAX_COUNT:,}")
    if p.num_timesteps <= 0:
        raise ConfigError(f"--num-timesteps must be positive, got {p.num_timesteps}")
    if p.num_timesteps > MAX_TIMESTEPS:
        raise ConfigError(f"--num-timesteps must be at most 2**53, got {p.num_timesteps}")
    if not 0 <= cfg.seed <= MAX_SEED:
        raise ConfigError(f"--seed must be an integer from 0 to {MAX_SEED} (2**32 - 1), got {cfg.seed}")
    for name in ("eval_episodes", "eval_episodes_per_row"):
        if not 1 <= getattr(cfg, name) <= MAX_COUNT:
            raise ConfigError(f"{_flag(name)} must be at least 1, got {getattr(cfg, name)}"
                              if getattr(cfg, name) < 1 else f"{_flag(name)} must be at most {MAX_COUNT:,}")
    if any(not 0 < h <= MAX_COUNT for h in p.hidden_sizes):
        raise ConfigError(f"--hidden-sizes must be positive, got {' '.join(map(str, p.hidden_sizes))}")


def _check_ppo_numbers(p) -> None:
    """Every float of PPO finite and in the range its formula needs."""
    if not (_finite(p.learning_rate) and p.learning_rate > 0):
        raise ConfigError(f"--learning-rate must be a positive number, got {p.learning_rate}")
    if not (_finite(p.discounting) and 0 < p.discounting <= 1):
        raise ConfigError(f"--discounting must be in (0, 1], got {p.discounting}")
    if not (_finite(p.gae_lambda) and 0 <= p.gae_lambda <= 1):
        raise ConfigError(f"--gae-lambda must be in [0, 1], got {p.gae_lambda}")
    final = p.learning_rate_final
    if final is not None and not (_finite(final) and final >= 0):
        raise ConfigError(f"--learning-rate-final must be a number >= 0, got {final}")
    if not (_finite(p.entropy_cost) and p.entropy_cost >= 0):
        raise ConfigError(f"--entropy-cost must be a number >= 0, got {p.entropy_cost}")
    for name in ("clipping_epsilon", "reward_scaling"):
        if not (_finite(getattr(p, name)) and getattr(p, name) > 0):
            raise ConfigError(f"{_flag(name)} must be a positive number, got {getattr(p, name)}")
    if p.max_grad_norm is not None and not (_finite(p.max_grad_norm) and p.max_grad_norm > 0):
        raise ConfigError(f"--max-grad-norm must be a positive number (or None), got {p.max_grad_norm}")
    std = p.initial_action_std
    if std is not None and not (_finite(std) and 0 < std <= 10):
        raise ConfigError(f"--initial-action-std must be a number in (0, 10] (or None), got {std}")
    mean = p.initial_action_mean
    if mean is not None and not (len(mean) == len(C.ACTION_NAMES) and all(_finite(m) and -1 < m < 1 for m in mean)):
        raise ConfigError(f"--initial-action-mean must be {len(C.ACTION_NAMES)} numbers in (-1, 1) (offset x, y, z), "
                          f"got {' '.join(map(str, mean))}")
    if p.activation not in ACTIVATIONS:
        raise ConfigError(f"--activation must be one of {', '.join(ACTIVATIONS)}, got {p.activation!r}")


def _check_run_settings(cfg: TrainConfig) -> None:
    """Evaluation, target and timers."""
    if cfg.eval_conditions not in EVAL_CONDITIONS:
        raise ConfigError(f"--eval-conditions must be one of {', '.join(EVAL_CONDITIONS)}, got "
                          f"{cfg.eval_conditions!r}")
    if cfg.target_success is not None and not (_finite(cfg.target_success) and 0 <= cfg.target_success <= 1):
        raise ConfigError(f"--target-success must be a fraction in [0, 1], got {cfg.target_success}")
    if not (_finite(cfg.target_margin) and 0 <= cfg.target_margin < 1):
        raise ConfigError(f"--target-margin must be a fraction in [0, 1), got {cfg.target_margin}")
    if not (isinstance(cfg.target_confirmations, int) and cfg.target_confirmations >= 1):
        raise ConfigError(f"--target-confirmations must be a whole number >= 1, got {cfg.target_confirmations}")
    target, margin = cfg.target_success, cfg.target_margin
    if target is not None and stop_rule.landings_needed(target, cfg.eval_episodes, margin) is None:
        fewest = stop_rule.fewest_episodes(target, margin)
        if fewest is None:
            raise ConfigError("--target-success 1 needs a --target-margin above 0: no number of episodes "
                              "rules out 100 % success")
        raise ConfigError(f"--target-success {target:g} cannot be shown with --eval-episodes "
                          f"{cfg.eval_episodes}: even {cfg.eval_episodes} landings of {cfg.eval_episodes} do not "
                          f"rule out {100 * (target - margin):g} % success; give at least {fewest} episodes")
    for name in ("checkpoint_every", "progress_seconds"):
        if not (_finite(getattr(cfg, name)) and getattr(cfg, name) >= 0):
            raise ConfigError(f"{_flag(name)} must be 0 or more seconds, got {getattr(cfg, name)}")


def check_settings(cfg: TrainConfig) -> None:
    """ConfigError for any setting out of range, devices aside (needs no JAX): the
    command line checks it before JAX is imported."""
    _check_counts(cfg)
    _check_ppo_numbers(cfg.ppo)
    _check_run_settings(cfg)
    try:
        check_ranges(cfg.env)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def _check_devices(cfg: TrainConfig, local_devices: int, processes: int, backend: str) -> None:
    p, e = cfg.ppo, cfg.env
    if cfg.devices is not None and not 1 <= cfg.devices <= MAX_COUNT:
        raise ConfigError(f"--devices must be at least 1, got {cfg.devices}")
    if cfg.devices is not None and cfg.devices > local_devices:
        raise ConfigError(f"--devices {cfg.devices} asked for, but only {local_devices} "
                          f"{backend} device(s) are visible")
    n_dev = device_count(cfg, local_devices, processes)
    over = f"{n_dev} devices"
    if processes > 1:
        over += f" ({n_dev // processes} per process x {processes} processes)"
    if p.num_envs % n_dev:
        raise ConfigError(f"--num-envs {p.num_envs} does not divide evenly over {over}")
    if (p.batch_size * p.num_minibatches) % p.num_envs:
        raise ConfigError(f"--batch-size x --num-minibatches ({p.batch_size} x {p.num_minibatches}) "
                          f"must be a multiple of --num-envs {p.num_envs}")
    if p.batch_size % n_dev:  # each device's share is split into num_minibatches
        raise ConfigError(f"--batch-size {p.batch_size} does not divide evenly over {over}")
    eval_envs = num_eval_envs(cfg)
    if eval_envs % n_dev:
        raise ConfigError(f"the evaluation's {eval_envs} environments ({len(e.tasks) + 1} tasks x "
                          f"--eval-episodes {cfg.eval_episodes} / --eval-episodes-per-row "
                          f"{cfg.eval_episodes_per_row}, rounded up) do not divide evenly over {over}")


def check(cfg: TrainConfig, local_devices: int, processes: int, backend: str) -> None:
    """ConfigError for settings the trainer would reject with an assertion or worse (a batch
    that would deadlock jax 0.10's CPU LAPACK among them).

    ``local_devices``: devices this process sees; ``processes``: processes in the run.
    """
    check_settings(cfg)
    _check_devices(cfg, local_devices, processes, backend)
    refuse_lapack_hazard(cfg, local_devices, processes, backend)


def per_process_devices(cfg: TrainConfig, local_devices: int) -> int:
    """Devices each process trains on, of the ``local_devices`` it has."""
    return local_devices if cfg.devices is None else min(cfg.devices, local_devices)


def device_count(cfg: TrainConfig, local_devices: int, processes: int) -> int:
    """Devices the run trains on, over all processes."""
    return per_process_devices(cfg, local_devices) * processes


CPU_SAFE_FLAGS = ("--num-envs 48 --batch-size 48 --num-minibatches 4 --eval-episodes 36 "
                  "--eval-episodes-per-row 4 --target-margin 0.03")
"""Flags that keep the default preset's training and evaluation batch within
runtime.LAPACK_SAFE_BATCH on one device (48 + 9 rows x 10 tasks = 138 environments), with
enough evaluation episodes for its --target-success at a margin of 0.03 (without one, 95 %
needs 59 episodes a task), and a training step of 3 840 env steps
(the default batch over 48 environments would take 327 680: minutes per progress line on a CPU)."""


def refuse_lapack_hazard(cfg: TrainConfig, local_devices: int, processes: int, backend: str) -> None:
    """ConfigError, before anything compiles, when the batch per device would risk jax
    0.10's CPU LAPACK deadlock (training cannot split its batch as evaluation does)."""
    per_device = (cfg.ppo.num_envs + num_eval_envs(cfg)) // device_count(cfg, local_devices, processes)
    refusal = runtime.cpu_lapack_refusal(per_device, backend,
                                         f"mjx-landing-train {CPU_SAFE_FLAGS} (or --preset smoke)")
    if refusal:
        raise ConfigError(refusal)
