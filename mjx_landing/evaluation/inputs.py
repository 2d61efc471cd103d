"""eval.py's flags turned into tasks, grids, ranges and EnvConfig overrides, with one-line
errors for values no evaluation can run with."""

import dataclasses
import math

import numpy as np

from mjx_landing import constants as C
from mjx_landing.evaluation import video
from mjx_landing.evaluation.config import EvalConfig
from mjx_landing.task.config import TASKS_SYNTAX, EnvConfig, check_ranges, check_task, tasks_from_text

SINGLE_CONDITION_FLAGS = ("start_radius", "start_elevation", "start_azimuth", "motor_tau", "video")
"""eval.py's flags that set one condition, which a --suite sets for each of its own."""


class EvalInputError(ValueError):
    """Bad evaluation input; the message is one line for the user."""


def parse_tasks(text: str | None) -> list[tuple[float, float]]:
    """Parses --tasks (``tasks_from_text``); None gives the training tasks plus the unseen task."""
    if text is None:
        return [*C.TRAINING_TASKS, C.UNSEEN_TASK]
    try:
        tasks = list(tasks_from_text(text))
        for v, w in tasks:
            check_task(v, w)
    except ValueError as e:
        raise EvalInputError(str(e)) from None
    if not tasks:
        raise EvalInputError(f"--tasks holds no task: expected {TASKS_SYNTAX}")
    return tasks


DEFAULT_GRID = "0:0.4:9,-1:1:9"
MAX_GRID = 1000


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
        if n > MAX_GRID:
            raise EvalInputError(f"--grid {text!r}: at most {MAX_GRID} points per axis")
        out.append([float(x) for x in np.linspace(lo, hi, n)])
    for v in (out[0][0], out[0][-1]):
        for w in (out[1][0], out[1][-1]):
            try:
                check_task(v, w, "--grid")
            except ValueError as e:
                raise EvalInputError(str(e)) from None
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


DEFAULT_EPISODES = 32
MAX_SEED = 2**32 - 1
"""Seeds run from 0 to this (a PRNG key holds 32 bits of it; larger ones would overflow)."""
MAX_EPISODES = 10**6


def check_flags(cfg: EvalConfig) -> None:
    """EvalInputError for flag values no evaluation can run with (before anything loads)."""
    if cfg.episodes is not None and cfg.episodes <= 0:
        raise EvalInputError(f"--episodes must be positive, got {cfg.episodes}")
    if cfg.episodes is not None and cfg.episodes > MAX_EPISODES:
        raise EvalInputError(f"--episodes must be at most {MAX_EPISODES:,}, got {cfg.episodes}")
    if not 0 <= cfg.seed <= MAX_SEED:
        raise EvalInputError(f"--seed must be an integer from 0 to {MAX_SEED} (2**32 - 1), got {cfg.seed}")
    if cfg.action_delay < 0:
        raise EvalInputError(f"--action-delay must be 0 or more policy steps, got {cfg.action_delay}")
    if not (math.isfinite(cfg.obs_noise) and cfg.obs_noise >= 0):
        raise EvalInputError(f"--obs-noise must be a standard deviation >= 0, got {cfg.obs_noise}")
    if cfg.motor_tau is not None and not (math.isfinite(cfg.motor_tau) and cfg.motor_tau > 0):
        raise EvalInputError(f"--motor-tau must be a time constant > 0 s, got {cfg.motor_tau}")
    if cfg.still_air and (cfg.ground_effect or cfg.drag or cfg.motor_tau is not None):
        raise EvalInputError("--still-air turns the air off: it does not combine with --ground-effect, --drag "
                             "or --motor-tau")
    if cfg.episode_length is not None and cfg.episode_length <= 0:
        raise EvalInputError(f"--episode-length must be positive, got {cfg.episode_length}")
    if cfg.episode_length is not None and cfg.episode_length > 10**9:
        raise EvalInputError(f"--episode-length must be at most 1,000,000,000, got {cfg.episode_length}")
    if cfg.video and (cfg.video_width < 16 or cfg.video_height < 16 or cfg.video_width % 2 or cfg.video_height % 2):
        raise EvalInputError("--video-width and --video-height must be even and at least 16 pixels")
    if cfg.grid is not None and cfg.tasks is not None and cfg.suite is None:
        raise EvalInputError("--grid and --tasks exclude each other")
    if cfg.conditions is not None and cfg.suite is None:
        raise EvalInputError("--conditions selects conditions of a --suite: give --suite too")


def check_suite_flags(cfg: EvalConfig) -> None:
    """EvalInputError for single-condition flags given with --suite, which sets each
    condition itself."""
    given = [f for f in SINGLE_CONDITION_FLAGS if getattr(cfg, f) is not None]
    given += [f for f in ("action_delay", "obs_noise", "ground_effect", "drag", "still_air") if getattr(cfg, f)]
    if given:
        flag = "--" + given[0].replace("_", "-")
        raise EvalInputError(f"{flag} does not combine with --suite, which sets each condition itself")


def check_video_rate(cfg: EvalConfig, env_cfg: EnvConfig) -> None:
    """EvalInputError unless ``--video-fps`` divides the control rate of the policy's
    environment (``1 / control_dt``): every frame is a state the physics ran through."""
    if cfg.video and video.frame_stride(env_cfg.control_dt, cfg.video_fps) is None:
        rates = ", ".join(map(str, video.rates(env_cfg.control_dt)))
        raise EvalInputError(f"--video-fps {cfg.video_fps} must divide the control rate "
                             f"{1 / env_cfg.control_dt:g} Hz: one of {rates}")


def flag_overrides(cfg: EvalConfig, env_cfg: EnvConfig) -> dict:
    """The EnvConfig fields the single-condition flags set: start ranges, latency, noise,
    the air's effects (or their absence, ``--still-air``)."""
    out = {}
    for name in ("start_radius", "start_elevation", "start_azimuth"):
        text = getattr(cfg, name)
        if text is not None:
            out[name] = parse_range(text, f"--{name.replace('_', '-')}", getattr(env_cfg, name))
    if cfg.action_delay:
        out["action_delay"] = (cfg.action_delay, cfg.action_delay)
    if cfg.obs_noise:
        out["obs_noise_pos"] = out["obs_noise_vel"] = (cfg.obs_noise, cfg.obs_noise)
    if cfg.ground_effect:
        out["ground_effect"] = True
    if cfg.drag:
        out["rotor_drag"] = True
    if cfg.motor_tau is not None:
        out["motor_tau"] = cfg.motor_tau
    if cfg.still_air:
        out.update(ground_effect=False, rotor_drag=False, motor_tau=None)
    return out


def configured(env_cfg: EnvConfig, overrides: dict) -> EnvConfig:
    """``env_cfg`` with ``overrides``; EvalInputError (one line) for ranges it cannot draw."""
    out = dataclasses.replace(env_cfg, **overrides)
    try:
        check_ranges(out)
    except ValueError as e:
        raise EvalInputError(str(e)) from None
    return out
