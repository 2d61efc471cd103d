"""Setting a training run up and starting it: the environments and compiled stages for a
config, a resumed run's checks, the run folder opened, and the loop state to begin from
(``programs.init``, or the newest readable checkpoint).

``loop.train`` runs these stages first, in this order: ``setup`` -> ``open_folder`` (every
check first, then the first write) -> ``start``.
"""

import dataclasses
import json
import pathlib
import sys

import jax

from mjx_landing import constants as C
from mjx_landing import files, runtime
from mjx_landing.task import env as landing_env
from mjx_landing.task import randomize, wrappers
from mjx_landing.task.config import shaping_discount_of
from mjx_landing.training import checkpoints, hosts, ppo, run_folder, stop_rule
from mjx_landing.training.config import ConfigError, TrainConfig, num_eval_envs

FIXED_ON_RESUME = {"ppo": ("hidden_sizes", "activation", "normalize_observations", "num_envs"),
                   "": ("eval_episodes", "eval_episodes_per_row")}
"""Settings a checkpoint's arrays depend on: a resumed run cannot change them."""


@dataclasses.dataclass
class HostLedger:
    """The host's side of the loop state, saved in each checkpoint's meta."""

    step: int = 0  # env steps trained
    elapsed_s: float = 0.0  # the run's wall time when the checkpoint was written
    metrics_rows: int = 0  # rows in metrics.jsonl
    evaluations: int = 0  # finished evaluations
    eval_step: int = 0  # env steps of the policy under evaluation
    eval_began_s: float = 0.0  # the run's elapsed time when that evaluation began
    target_step: int | None = None  # env steps of the policy that reached the target
    target_s: float | None = None  # the run's elapsed time when that was seen
    passes: int = 0  # passing evaluations in a row, the last one's included (stop_rule.streak)
    processes: int = 0  # processes of the run (0: not recorded)
    devices: int = 0  # devices of the run, over all processes (0: not recorded)


@dataclasses.dataclass(frozen=True)
class Setup:
    """What ``setup`` builds for a config: the environment, the compiled stages and the batch."""

    cfg: TrainConfig
    env: landing_env.LandingEnv  # the unwrapped training env
    programs: ppo.Programs
    lead: bool  # this process writes the run folder
    devices: int  # over all processes
    local_devices: int
    steps_per_update: int  # env steps of one training step, all devices
    num_eval_envs: int  # evaluation rows, all devices
    landings_needed: int | None  # per training task, for the target (None: no target)


# --- Set-up --------------------------------------------------------------------------------------
def environments(cfg: TrainConfig):
    """(the training env, it wrapped for training, the evaluation env wrapped alike): the
    evaluation's tasks are the training tasks, exact, then the unseen one, under nominal
    conditions (``randomize.nominal``) or, with ``eval_conditions`` "training", drawing the
    training's randomisation (a command change takes its new task from the training's task
    box), in a state of the training envs' layout."""
    env = landing_env.LandingEnv(cfg.env)
    judged = dataclasses.replace(cfg.env, tasks=(*cfg.env.tasks, C.UNSEEN_TASK), task_jitter=(0.0, 0.0),
                                 task_box=None)
    if cfg.eval_conditions == "training":
        draws = dataclasses.replace(judged, task_box=cfg.env.task_box)
    else:
        draws = randomize.nominal(cfg.env)
    judge = landing_env.LandingEnv(judged, physics=env.physics, draws=draws)
    limit = cfg.env.episode_length
    return (env, wrappers.wrap_for_training(env, limit, cfg.ppo.staggered_starts),
            wrappers.wrap_for_training(judge, limit))


def device_info(devices: int) -> dict:
    first = jax.devices()[0]
    return {"kind": first.device_kind, "platform": first.platform, "count": devices}


def setup(cfg: TrainConfig) -> Setup:
    """Builds the env and the programs for ``cfg`` (``check``ed already)."""
    cfg = dataclasses.replace(cfg, env=shaping_discount_of(cfg.env, cfg.ppo.discounting))
    local = hosts.local_devices(cfg)
    devices = local * jax.process_count()
    env, train_env, eval_env = environments(cfg)
    eval_envs = num_eval_envs(cfg)
    programs = ppo.make_programs(train_env, eval_env, cfg.ppo, num_envs=cfg.ppo.num_envs,
                                 num_eval_envs=eval_envs, num_eval_tasks=len(cfg.env.tasks) + 1,
                                 eval_episodes=cfg.eval_episodes, devices=devices)
    p = cfg.ppo
    needed = None if cfg.target_success is None else stop_rule.landings_needed(
        cfg.target_success, cfg.eval_episodes, cfg.target_margin)
    return Setup(cfg, env, programs, hosts.is_lead(), devices, local,
                 p.batch_size * p.num_minibatches * p.unroll_length, eval_envs, needed)


def check_resumable(cfg: TrainConfig, run_dir: pathlib.Path) -> None:
    """ConfigError when ``cfg`` changes what the run's checkpoints hold."""
    try:
        saved = json.loads((run_dir / run_folder.CONFIG).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"--resume {cfg.resume}: cannot read its config.json ({e})") from None
    now = json.loads(json.dumps(dataclasses.asdict(cfg)))
    for section, names in FIXED_ON_RESUME.items():
        before = saved.get(section, {}) if section else saved
        after = now[section] if section else now
        for name in names:
            if name in before and before[name] != after[name]:
                raise ConfigError(f"--{name.replace('_', '-')} {after[name]} differs from the resumed "
                                  f"run's {before[name]}: its checkpoint holds other arrays")


def load_resumed(s: Setup, run_dir: pathlib.Path):
    """(state, meta, path) of the newest readable checkpoint of the run ``s.cfg`` resumes;
    ConfigError (one line) when its settings differ or no checkpoint reads back. Writes
    nothing."""
    check_resumable(s.cfg, run_dir)
    book = checkpoints.newest_meta(run_dir).get("book", {})  # the layout before the arrays' shapes
    hosts.check_same_layout(book.get("processes", 0), book.get("devices", 0), s.devices)
    try:
        return checkpoints.load_latest(run_dir, template(s),
                                       lambda line: print(line, file=sys.stderr, flush=True))
    except checkpoints.CheckpointError as e:
        raise ConfigError(f"--resume {s.cfg.resume}: {e}") from None


def open_folder(s: Setup, run_dir: pathlib.Path, lock: run_folder.Lock | None):
    """Before the first step, and before anything in the folder is written: a resumed run's
    settings and checkpoint checked (a refused resume leaves the folder as it was). Then the
    run takes the folder: --overwrite empties it, a killed writer's temporary files go,
    config.json is written and the compile cache switched on. Returns ``load_resumed``'s
    triple, or None for a fresh run."""
    resumed = load_resumed(s, run_dir) if s.cfg.resume else None
    runtime.enable_compile_cache(s.cfg.compile_cache)
    if not s.lead:
        return resumed
    if s.cfg.overwrite and not s.cfg.resume:
        run_folder.empty(run_dir)
    run_folder.sweep_temporary(run_dir)
    if lock is not None:
        lock.claim()
    files.write_json(run_dir / run_folder.CONFIG, dataclasses.asdict(s.cfg))
    return resumed


# --- Start ---------------------------------------------------------------------------------------
def init_keys(s: Setup) -> tuple[jax.Array, jax.Array]:
    """``programs.init``'s keys: one per local device (environments, exploration), this
    process's share of one key per device of the run (so a device's key does not depend on
    how the devices are spread over processes), and one for the networks, the same on
    every process."""
    global_key, local_key = jax.random.split(jax.random.PRNGKey(s.cfg.seed))
    first = jax.process_index() * s.local_devices
    per_device = jax.random.split(jax.random.fold_in(local_key, 0), s.devices)  # (devices, key)
    return per_device[first:first + s.local_devices], global_key


def template(s: Setup):
    """The shapes and dtypes of the loop state (no compile): what a checkpoint must hold."""
    return jax.eval_shape(s.programs.init, *init_keys(s))


def start(s: Setup, run_dir: pathlib.Path, say, resumed) -> tuple[ppo.LoopState, HostLedger, bool]:
    """A fresh state from the seed, or ``resumed`` (``open_folder``'s checkpoint: state,
    meta, path); True where an evaluation is still to begin.

    On several hosts each process holds other environments, and only process 0's are in
    a checkpoint: a resumed multi-host run restores the learner and draws its environments,
    PRNG key and evaluation afresh (the evaluation begins with the restored policy).
    """
    keys = init_keys(s)
    if resumed is None:
        return s.programs.init(*keys), HostLedger(processes=jax.process_count(), devices=s.devices), True
    saved, meta, path = resumed
    ledger = HostLedger(**meta["book"])
    if ledger.target_step is not None or jax.process_count() > 1:
        # A run that ended at its target starts a new streak, and several hosts do not
        # restore the snapshot a streak confirms.
        ledger.passes = 0
    if jax.process_count() > 1:
        state = s.programs.init(*keys).replace(learner=ppo.to_devices(saved.learner))
        what = "learner restored, environments drawn afresh (several hosts)"
        begin = True  # nothing of an evaluation in flight was restored
    else:
        state = ppo.to_devices(saved)
        what = ("policy, value function, Adam state, normaliser, environments, evaluation in "
                "flight and PRNG key restored")
        begin = ledger.target_step is not None  # a run that ended at its target evaluates anew
    if s.lead:
        run_folder.keep_metrics(run_dir / run_folder.METRICS, ledger.metrics_rows)
    say(f"resuming {run_dir} from checkpoint {path.name} (step {ledger.step:,}): {what}")
    return state, ledger, begin
