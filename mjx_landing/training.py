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
import shutil
import signal
import sys
import threading
import time

import jax
import numpy as np
from brax.training.acme import running_statistics
from brax.training.agents.ppo import checkpoint as ppo_checkpoint
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from mjx_landing import compat, export
from mjx_landing import constants as C
from mjx_landing import env as landing_env
from mjx_landing import wrappers
from mjx_landing.config import TrainConfig


class ConfigError(ValueError):
    """A configuration a run cannot start with; its message is one line for the user."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped ``train``: ``policy_path`` holds the policy of env step ``step``
    (None if the run was stopped before its first policy). The message is one line."""

    def __init__(self, step: int, policy_path, resume_dir=None):
        self.step, self.policy_path = int(step), policy_path
        text = f"interrupted at step {self.step:,}: "
        text += f"policy saved to {policy_path}" if policy_path else "no policy yet, nothing saved"
        if resume_dir is not None:
            text += f"; continue with --resume {resume_dir} --out {resume_dir}"
        super().__init__(text)


class InterruptGuard:
    """Ctrl-C (SIGINT) around ``ppo.train``, which is one blocking call.

    The first SIGINT only asks to stop: the next ``policy_params_fn`` call (wrapped by
    ``track``; Brax makes it after every training epoch, from Python, outside compiled
    code) first saves the policy and checkpoint as usual, then raises KeyboardInterrupt.
    A second SIGINT raises KeyboardInterrupt at once. Leaving the ``with`` block on a
    KeyboardInterrupt writes the latest parameters seen to policy.npz again (a save the
    interrupt cut short leaves the previous file) and raises ``TrainingInterrupted``.
    """

    def __init__(self, save_policy, policy_path, offset: int = 0, resume_dir=None, stream=sys.stderr):
        self.save_policy = save_policy  # (global step, params) -> None
        self.policy_path = policy_path
        self.offset = int(offset)
        self.resume_dir = resume_dir  # a folder --resume can continue (checkpoints written)
        self.stream = stream
        self.latest = None  # (global step, params) of the last policy_params_fn call
        self.requested = False
        self._installed = False
        self._previous = None

    def track(self, fn):
        def policy_params_fn(step, make_policy, params):
            self.latest = (self.offset + int(step), params)
            fn(step, make_policy, params)
            if self.requested:
                raise KeyboardInterrupt
        return policy_params_fn

    def _on_sigint(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        try:
            print("Ctrl-C: stopping after this epoch, once the policy is saved (Ctrl-C again: "
                  "stop now with the last evaluation's policy)", file=self.stream, flush=True)
        except RuntimeError:  # the stream was being written when the signal came
            pass

    @staticmethod
    def _main_thread() -> bool:
        return threading.current_thread() is threading.main_thread()

    @staticmethod
    def _set_sigint(handler):
        """Installs ``handler`` and returns the one it replaced (SIG_DFL if set outside Python)."""
        previous = signal.signal(signal.SIGINT, handler)
        return signal.SIG_DFL if previous is None else previous

    def __enter__(self):
        if self._main_thread():
            self._previous, self._installed = self._set_sigint(self._on_sigint), True
        return self

    def __exit__(self, exc_type, exc, tb):
        if self._installed:
            self._set_sigint(self._previous)
            self._installed = False
        if exc_type is None or not issubclass(exc_type, KeyboardInterrupt):
            return False
        if isinstance(exc, TrainingInterrupted):
            return False
        ignored = self._set_sigint(signal.SIG_IGN) if self._main_thread() else None
        try:  # no further Ctrl-C may cut this save short
            if self.latest is None:
                raise TrainingInterrupted(self.offset, None) from None
            step, params = self.latest
            self.save_policy(step, params)
            resumable = self.resume_dir is not None and step > self.offset
            raise TrainingInterrupted(step, self.policy_path, self.resume_dir if resumable else None) from None
        finally:
            if ignored is not None:
                self._set_sigint(ignored)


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


def distributed_requested(cfg: TrainConfig) -> bool:
    """True when ``cfg`` asks for a multi-process run (jax.distributed.initialize)."""
    return bool(cfg.distributed or cfg.coordinator or cfg.num_processes is not None
                or cfg.process_id is not None)


def validate_distributed(cfg: TrainConfig) -> None:
    """ConfigError for multi-host settings that cannot work; touches no JAX backend."""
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
    missing = [flag for flag, value in (("--coordinator", cfg.coordinator),
                                        ("--num-processes", cfg.num_processes),
                                        ("--process-id", cfg.process_id)) if value is None]
    if distributed_requested(cfg) and missing:
        given = [f for f in ("--coordinator", "--num-processes", "--process-id") if f not in missing]
        raise ConfigError(f"{' and '.join(given)} given without {' and '.join(missing)}: a "
                          "multi-host run needs all three (or --distributed True to let JAX "
                          "detect the rest from the cluster)")


def init_distributed(cfg: TrainConfig) -> bool:
    """Calls ``jax.distributed.initialize`` when ``cfg`` asks for a multi-process run.

    Must run before anything touches a JAX backend (``validate`` does:
    ``jax.local_device_count``); ``train`` calls it first. True if JAX's distributed
    system is up (now or already), False for a single-process run. Raises ConfigError
    (one line) for bad settings or when the initialisation fails.
    """
    validate_distributed(cfg)
    if not distributed_requested(cfg):
        return False
    if jax.distributed.is_initialized():  # a second train() in the same process
        return True
    try:
        jax.distributed.initialize(coordinator_address=cfg.coordinator,
                                   num_processes=cfg.num_processes, process_id=cfg.process_id)
    except (RuntimeError, ValueError, TypeError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        hint = ""
        if cfg.distributed and cfg.coordinator is None and "coordinator" in reason.lower():
            hint = (" (no Slurm, Open MPI or TPU cluster and no JAX_COORDINATOR_ADDRESS found: "
                    "give --coordinator, --num-processes and --process-id)")
        raise ConfigError(f"jax.distributed.initialize failed: {reason}{hint}") from None
    return True


def is_lead_process() -> bool:
    """True on the process that writes the run folder: process 0 (the only process of a
    run without jax.distributed)."""
    return jax.process_index() == 0


def device_count(cfg: TrainConfig) -> int:
    local = jax.local_device_count()
    if cfg.devices is None:
        return local * jax.process_count()
    return min(cfg.devices, local) * jax.process_count()


def validate(cfg: TrainConfig) -> None:
    """Raises ConfigError for settings Brax would reject with an assertion or worse.

    Starts a JAX backend (it counts devices): call ``init_distributed`` before it, which
    also checks the multi-host settings (``validate_distributed``).
    """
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
    over = f"{n_dev} devices"
    if jax.process_count() > 1:
        over += f" ({n_dev // jax.process_count()} per process x {jax.process_count()} processes)"
    if p.num_envs % n_dev:
        raise ConfigError(f"--num-envs {p.num_envs} does not divide evenly over {over}")
    if (p.batch_size * p.num_minibatches) % p.num_envs:
        raise ConfigError(
            f"--batch-size x --num-minibatches ({p.batch_size} x {p.num_minibatches}) "
            f"must be a multiple of --num-envs {p.num_envs}"
        )
    if p.batch_size % n_dev:  # Brax splits each device's share into num_minibatches
        raise ConfigError(f"--batch-size {p.batch_size} does not divide evenly over {over}")
    if p.activation not in ("relu", "tanh", "swish"):
        raise ConfigError(f"--activation must be relu, tanh or swish, got {p.activation!r}")
    if any(h <= 0 for h in p.hidden_sizes):
        raise ConfigError(f"--hidden-sizes must be positive, got {' '.join(map(str, p.hidden_sizes))}")
    if not (p.learning_rate > 0 and math.isfinite(p.learning_rate)):
        raise ConfigError(f"--learning-rate must be a positive number, got {p.learning_rate}")
    if not 0 < p.discounting <= 1:
        raise ConfigError(f"--discounting must be in (0, 1], got {p.discounting}")
    e = cfg.env
    if cfg.env.episode_length <= 0:
        raise ConfigError(f"--episode-length must be positive, got {cfg.env.episode_length}")
    for name in ("control_steps", "landing_steps"):
        if getattr(e, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(e, name)}")
    for name in ("physics_dt", "control_dt", "action_limit", "boundary"):
        value = getattr(e, name)
        if not (value > 0 and math.isfinite(value)):
            raise ConfigError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    substeps = round(e.control_dt / e.physics_dt)
    if substeps < 1 or abs(substeps * e.physics_dt - e.control_dt) > 1e-9:
        raise ConfigError(f"--physics-dt {e.physics_dt} must divide --control-dt {e.control_dt} into whole steps")
    if not e.tasks:
        raise ConfigError("--tasks holds no task: give speed and turn rate pairs, e.g. --tasks 0.1 0 0.2 0.5")
    if not all(math.isfinite(x) for task in e.tasks for x in task):
        raise ConfigError(f"--tasks must be finite numbers, got {e.tasks}")
    if not all(x >= 0 and math.isfinite(x) for x in e.task_jitter):
        raise ConfigError(f"--task-jitter must be two numbers >= 0 (m/s, rad/s), got "
                          f"{' '.join(map(str, e.task_jitter))}")


def prepare_run_dir(out: str) -> pathlib.Path:
    """Creates the run folder and proves it writable, or raises ConfigError."""
    run_dir = pathlib.Path(out).expanduser()
    problem = export.writable_folder(run_dir)
    if problem:
        raise ConfigError(f"cannot write to output folder {run_dir}: {problem}")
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


class CompileClock:
    """Adds up JAX's compile-time events while it is entered (a context manager).

    Tracing, lowering to MLIR, XLA compilation and reads from the persistent compilation
    cache are what a run spends before its first step; ``summary()`` says how long each took.
    """

    EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
        "/jax/core/compile/backend_compile_duration": "xla",
        "/jax/compilation_cache/cache_retrieval_time_sec": "cache",
    }

    def __init__(self):
        self.seconds = dict.fromkeys(self.EVENTS.values(), 0.0)
        self.cache_hits = 0

    def _on_duration(self, event, duration, **_):
        key = self.EVENTS.get(event)
        if key is not None:
            self.seconds[key] += float(duration)

    def _on_event(self, event, **_):
        if event == "/jax/compilation_cache/cache_hits":
            self.cache_hits += 1

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)
        jax.monitoring.register_event_listener(self._on_event)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self._on_duration)
        jax.monitoring.unregister_event_listener(self._on_event)
        return False

    @property
    def total(self) -> float:
        return sum(self.seconds.values())

    def summary(self) -> str:
        s = self.seconds
        return (f"{self.total:.1f} s compiling (XLA {s['xla']:.1f} s, tracing and lowering "
                f"{s['trace'] + s['lower']:.1f} s, {self.cache_hits} program(s) read from the "
                f"persistent cache in {s['cache']:.1f} s)")


class RunLogger:
    """Progress lines on stdout, one JSON line per evaluation in metrics.jsonl and, given a
    TensorBoard ``writer``, every metric as a scalar.

    Brax calls ``progress`` after every evaluation (``eval/...`` and ``training/...``
    metrics) and, with ``log_training_metrics``, in between from inside the compiled
    training loop (``episode/...``: the training episodes finished since the last line).
    Brax counts env steps from 0 in every ``ppo.train`` call; ``step_offset`` (the restored
    checkpoint's step on resume) makes every logged step global, and ``elapsed_offset``
    continues the run's ``elapsed_s``.
    """

    def __init__(self, run_dir: pathlib.Path, total_steps: int, stream=sys.stdout,
                 step_offset: int = 0, elapsed_offset: float = 0.0, writer=None, clock=None,
                 write: bool = True):
        self.metrics_path = run_dir / "metrics.jsonl"
        self.write = write  # False: metrics.jsonl is another process's to write
        self.total = total_steps
        self.stream = stream
        self.start = time.time()
        self.step_offset = int(step_offset)
        self.elapsed_offset = float(elapsed_offset)
        self.writer = writer
        self.clock = clock
        self.last_success = float("nan")
        self.last_eval_step = None
        self.compiled = False
        self._anchor = None  # (time, step) of the first line after compilation: ETA base
        self._logged = set()
        if self.metrics_path.exists():
            self._logged = {json.loads(line)["step"] for line in self.metrics_path.read_text().splitlines() if line}

    def say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def progress(self, step: int, metrics: dict) -> None:
        now = time.time()
        elapsed = now - self.start
        step = int(step) + self.step_offset
        training = any(k.startswith("episode/") for k in metrics)
        if not training and "eval/episode_landed" in metrics:
            self.last_success = float(metrics["eval/episode_landed"])
            self.last_eval_step = step
            if step not in self._logged and self.write:
                self._logged.add(step)
                self._append_jsonl(step, self.elapsed_offset + elapsed, metrics)
        if self.writer is not None:
            for k, v in metrics.items():
                self.writer.add_scalar(k, float(np.asarray(v)), step)
            if not training:
                self.writer.flush()
        if step > self.step_offset and not self.compiled:
            self.compiled = True
            detail = f"; {self.clock.summary()}" if self.clock is not None else ""
            self.say(f"compiled: the first training steps ran {elapsed:.1f} s after the start{detail}")
        if step > self.step_offset and self._anchor is None:
            self._anchor = (now, step)
        if training:
            rate = float(metrics.get("episode/sps", 0.0))
        else:
            rate = float(metrics.get("training/sps", metrics.get("steps_per_second", 0.0)))
        frac = min(step / self.total, 1.0) if self.total else 1.0
        eta = float("nan")
        if self._anchor is not None and step > self._anchor[1]:
            eta = (self.total - step) * (now - self._anchor[0]) / (step - self._anchor[1])
        elif step >= self.total:
            eta = 0.0
        eta_txt = _format_duration(eta) if math.isfinite(eta) else "?"
        if training:
            what = (f"training episodes: success {100 * float(metrics.get('episode/landed', math.nan)):.1f}%, "
                    f"reward {float(metrics.get('episode/sum_reward', math.nan)):.2f}")
        else:
            what = f"eval success {100 * self.last_success:.1f}%"
            if "eval/episode_reward" in metrics:
                what += f", reward {float(metrics['eval/episode_reward']):.2f}"
        self.say(
            f"[{100 * frac:5.1f}%] step {step:,}/{self.total:,} | {rate:,.0f} steps/s | "
            f"elapsed {_format_duration(elapsed)} | ETA {eta_txt} | {what}"
        )

    def _append_jsonl(self, step: int, elapsed: float, metrics: dict) -> None:
        row = {"step": int(step), "elapsed_s": round(elapsed, 3)}
        row.update({k: float(np.asarray(v)) for k, v in metrics.items()})
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")


CHECKPOINTS = "checkpoints"
ARCHITECTURE = ("hidden_sizes", "activation", "normalize_observations")
"""PPOConfig fields a checkpoint fixes: a resumed run cannot change them."""


def checkpoints(run_dir) -> list[tuple[int, pathlib.Path]]:
    """The run's complete checkpoints as (step, folder), oldest first."""
    root = pathlib.Path(run_dir) / CHECKPOINTS
    if not root.is_dir():
        return []
    return sorted((int(p.name), p) for p in root.iterdir() if p.is_dir() and p.name.isdigit())


def save_checkpoint(run_dir: pathlib.Path, step: int, params, config) -> pathlib.Path:
    """Brax's PPO checkpoint of ``params`` (normaliser, policy, value) as
    RUN_DIR/checkpoints/<step, 12 digits>; written beside it and renamed into place, so a
    run killed while writing leaves no partial checkpoint behind to resume from."""
    root = run_dir / CHECKPOINTS
    root.mkdir(exist_ok=True)
    staging = (root / ".incomplete").resolve()
    shutil.rmtree(staging, ignore_errors=True)
    ppo_checkpoint.save(staging, int(step), params, config)
    final = root / f"{int(step):012d}"
    shutil.rmtree(final, ignore_errors=True)
    os.replace(staging / final.name, final)
    shutil.rmtree(staging, ignore_errors=True)
    return final


@dataclasses.dataclass
class ResumePoint:
    """Where a resumed run starts: its latest checkpoint."""

    step: int
    path: pathlib.Path
    params: tuple  # (normaliser, policy, value), as brax's checkpoint.load gives them
    elapsed_s: float  # the run's elapsed_s at that step, from metrics.jsonl


def _read_metrics(path: pathlib.Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut short by a kill
            pass
    return rows


def resume_point(cfg: TrainConfig, run_dir: pathlib.Path, write: bool = True) -> ResumePoint:
    """Checks that ``cfg`` can continue the run in ``run_dir`` and loads its last checkpoint.

    metrics.jsonl keeps the rows up to the checkpoint's step (later ones, if a run died
    between writing them and its next checkpoint, are dropped: those steps are retrained);
    ``write=False`` (processes other than 0) only reads.
    """
    try:
        saved = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"--resume {cfg.resume}: cannot read its config.json ({e})") from None
    now = json.loads(json.dumps(dataclasses.asdict(cfg.ppo)))
    for name in ARCHITECTURE:
        if name in saved.get("ppo", {}) and saved["ppo"][name] != now[name]:
            raise ConfigError(
                f"--{name.replace('_', '-')} {now[name]} differs from the resumed run's "
                f"{saved['ppo'][name]}: its checkpoint holds another network"
            )
    found = checkpoints(run_dir)
    if not found:
        raise ConfigError(
            f"--resume {cfg.resume}: no checkpoint in {run_dir / CHECKPOINTS} (a run writes one "
            "at each evaluation after step 0)"
        )
    step, path = found[-1]
    params = tuple(ppo_checkpoint.load(path.resolve()))
    metrics_path = run_dir / "metrics.jsonl"
    rows = [r for r in _read_metrics(metrics_path) if r.get("step", math.inf) <= step]
    if write:
        text = "".join(json.dumps(r) + "\n" for r in rows)
        export.atomic_write(metrics_path, lambda f: f.write(text.encode()))
    return ResumePoint(step, path, params, float(rows[-1]["elapsed_s"]) if rows else 0.0)


def session_schedule(cfg: TrainConfig, done_steps: int) -> tuple[int, int]:
    """(num_timesteps, num_evals) for ``ppo.train`` to train the steps left after
    ``done_steps``, with about as many steps between evaluations as the whole run has."""
    p = cfg.ppo
    left = p.num_timesteps - done_steps
    if done_steps == 0:
        return p.num_timesteps, p.num_evals
    epochs = max(1, math.ceil(max(p.num_evals - 1, 1) * left / p.num_timesteps))
    return left, epochs + 1


def steps_trained(p, num_timesteps: int, num_evals: int) -> int:
    """Env steps one ``ppo.train(num_timesteps, num_evals)`` call runs: whole training
    steps of batch_size x num_minibatches x unroll_length, as many per epoch as it takes
    (Brax's defaults action_repeat = 1 and num_resets_per_eval = 0, as ``train`` uses)."""
    per_training_step = p.batch_size * p.num_minibatches * p.unroll_length
    epochs = max(num_evals - 1, 1)
    return epochs * math.ceil(num_timesteps / (epochs * per_training_step)) * per_training_step


def _write_json(path: pathlib.Path, obj) -> None:
    export.atomic_write(path, lambda f: f.write(json.dumps(obj, indent=2).encode()))


def train(cfg: TrainConfig, stream=sys.stdout) -> TrainResult:
    """Runs Brax PPO on the landing env as ``cfg`` says and fills the run folder.

    With ``cfg.resume`` it continues that run (its folder must be ``cfg.out``) from its
    last checkpoint: policy, value function and observation normaliser are restored, the
    step count continues; see docs/resume.md for what is not.

    Multi-host (``cfg.coordinator``/``num_processes``/``process_id``/``distributed``):
    ``jax.distributed.initialize`` comes first, every process trains its share of the
    environments, and only process 0 writes the run folder (a resumed run's folder must be
    readable by every process: each loads the checkpoint).
    """
    init_distributed(cfg)  # before validate: it starts the JAX backend
    validate(cfg)
    if cfg.resume and pathlib.Path(cfg.resume).expanduser().resolve() != pathlib.Path(cfg.out).expanduser().resolve():
        raise ConfigError(f"--resume {cfg.resume} and --out {cfg.out} differ: a run continues in its own folder")
    lead = is_lead_process()
    run_dir = prepare_run_dir(cfg.out) if lead else pathlib.Path(cfg.out).expanduser()
    resume = resume_point(cfg, run_dir, write=lead) if cfg.resume else None
    enable_compile_cache(cfg.compile_cache)
    compat.install()

    env_cfg = resolve_env_config(cfg)
    env = landing_env.LandingEnv(env_cfg)
    cfg = dataclasses.replace(cfg, env=env_cfg)
    metrics_path = run_dir / "metrics.jsonl"
    if lead:
        _write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    if resume is None and lead:
        if metrics_path.exists():
            metrics_path.unlink()
        shutil.rmtree(run_dir / CHECKPOINTS, ignore_errors=True)  # the overwritten run's
    offset = resume.step if resume else 0
    p = cfg.ppo
    num_timesteps, num_evals = session_schedule(cfg, offset)
    factory = network_factory(cfg)
    meta = policy_metadata(cfg, env)
    policy_path = run_dir / "policy.npz"

    def save_policy(step, params):
        if not lead:  # Brax calls policy_params_fn once on every process, at step 0
            return
        export.save_policy(policy_path, params[0], params[1], {**meta, "env_steps": int(step)})

    if not lead:  # the lead process prints the progress; this one says what it is
        local = device_count(cfg) // jax.process_count()
        print(f"process {jax.process_index()} of {jax.process_count()}: training on {local} "
              f"local {jax.default_backend()} device(s); process 0 writes the run folder and "
              "prints the progress", file=stream, flush=True)
        stream = open(os.devnull, "w")  # noqa: SIM115 -- closed with the process
    if resume is not None:
        print(f"resuming {run_dir} from checkpoint {resume.path.name} (step {resume.step:,}): "
              "policy, value function and observation normaliser restored; the Adam optimiser "
              "state, environment states and PRNG stream start afresh", file=stream, flush=True)
        if num_timesteps <= 0:
            save_policy(resume.step, resume.params)
            nets = factory(env.observation_size, env.action_size,
                           preprocess_observations_fn=running_statistics.normalize)
            print(f"nothing left to train: step {resume.step:,} >= --num-timesteps "
                  f"{p.num_timesteps:,}; policy at {policy_path}", file=stream, flush=True)
            return TrainResult(run_dir, resume.params, ppo_networks.make_inference_fn(nets), {},
                               resume.step)

    writer = None
    if cfg.tensorboard and lead:
        from tensorboardX import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tensorboard"))
    clock = CompileClock()
    logger = RunLogger(run_dir, p.num_timesteps, stream, step_offset=offset,
                       elapsed_offset=resume.elapsed_s if resume else 0.0, writer=writer, clock=clock,
                       write=lead)
    ckpt_config = ppo_checkpoint.network_config(
        observation_size=env.observation_size, action_size=env.action_size,
        normalize_observations=p.normalize_observations, network_factory=factory,
    )

    def on_params(step, make_policy, params):
        save_policy(offset + int(step), params)
        if int(step) > 0 and lead:  # local step 0: the initial (or just restored) parameters
            save_checkpoint(run_dir, offset + int(step), params, ckpt_config)

    guard = InterruptGuard(save_policy, policy_path, offset, resume_dir=run_dir)

    logger.say(
        f"training on {device_count(cfg)} {jax.default_backend()} device(s), {p.num_envs} envs, "
        f"{num_timesteps:,} steps ({num_evals} evaluations); compiling (a minute or more on a CPU)..."
    )
    warning = compat.cpu_lapack_warning(p.num_envs // device_count(cfg), jax.default_backend())
    if warning and lead:
        print(warning, file=sys.stderr, flush=True)
    try:
        with clock, guard, jax.default_matmul_precision("highest"):
            make_policy, params, metrics = ppo.train(
                environment=env,
                eval_env=landing_env.LandingEnv(dataclasses.replace(env_cfg, task_jitter=(0.0, 0.0))),
                num_timesteps=num_timesteps,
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
                network_factory=factory,
                seed=(cfg.seed + offset) % 2**31,
                num_evals=num_evals,
                num_eval_envs=p.num_eval_envs,
                deterministic_eval=True,
                log_training_metrics=cfg.progress_lines > 0,
                training_metrics_steps=max(1, math.ceil(num_timesteps / max(cfg.progress_lines, 1))),
                progress_fn=logger.progress,
                policy_params_fn=guard.track(on_params),
                restore_params=resume.params if resume else None,
            )
    finally:
        if writer is not None:
            writer.close()
    steps = logger.last_eval_step  # None on processes other than 0: Brax logs on process 0
    if steps is None:
        steps = offset + steps_trained(p, num_timesteps, num_evals)
    save_policy(steps, params)
    logger.say(f"done: {steps:,} steps in {_format_duration(time.time() - logger.start)} "
               f"({clock.summary()}); policy at {policy_path}")
    return TrainResult(run_dir, params, make_policy, metrics, steps)
