"""The training run, wired top to bottom: ``train(cfg)`` sets up, starts (or resumes), loops
over training steps until the target, the step budget or a stop signal, and finishes.

The stages, in the order they run: ``environments`` -> ``start`` (``programs.init`` or the
newest readable checkpoint) -> ``loop`` (``programs.step``; a finished evaluation is
scored, logged and may end the run; checkpoints on a timer) -> ``finish`` (policy,
checkpoint, summary.json). The PPO maths is ``mjx_landing.ppo``; the run folder, its
checkpoints, progress lines and signals each have their module.
"""

import contextlib
import dataclasses
import json
import os
import pathlib
import signal
import sys
import time

import jax
import numpy as np

from mjx_landing import cache, checkpoints, compat, distributed, export, files, ppo, progress
from mjx_landing import randomize, runfolder, signals, stop_rule, wrappers
from mjx_landing import constants as C
from mjx_landing import env as landing_env
from mjx_landing.config import TrainConfig, num_eval_envs, shaping_discount_of
from mjx_landing.report import write_report
from mjx_landing.validation import ConfigError, check

FIXED_ON_RESUME = {"ppo": ("hidden_sizes", "activation", "normalize_observations", "num_envs"),
                   "": ("eval_episodes", "eval_episodes_per_row")}
"""Settings a checkpoint's arrays depend on: a resumed run cannot change them."""


@dataclasses.dataclass
class Book:
    """The host's side of the loop state, saved in each checkpoint's meta."""

    step: int = 0  # env steps trained
    elapsed_s: float = 0.0  # the run's wall time when the checkpoint was written
    metrics_rows: int = 0  # rows in metrics.jsonl
    evaluations: int = 0  # finished evaluations
    eval_step: int = 0  # env steps of the policy under evaluation
    eval_began_s: float = 0.0  # the run's elapsed time when that evaluation began
    target_step: int | None = None  # env steps of the policy that reached the target
    target_s: float | None = None  # the run's elapsed time when that was seen


@dataclasses.dataclass
class TrainResult:
    run_dir: pathlib.Path
    params: tuple  # (normaliser, policy, value) of the final learner
    steps: int
    summary: dict
    stopped_by: int | None  # the signal that stopped the run, if one did


@dataclasses.dataclass(frozen=True)
class Setup:
    cfg: TrainConfig
    env: landing_env.LandingEnv  # the unwrapped training env
    programs: ppo.Programs
    lead: bool  # this process writes the run folder
    devices: int  # over all processes
    local_devices: int
    steps_per_update: int  # env steps of one training step, all devices
    num_eval_envs: int  # evaluation rows, all devices
    landings_needed: int | None  # per training task, for the target (None: no target)


# --- Set-up -----------------------------------------------------------------------------------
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
    wrap = lambda e: wrappers.wrap_for_training(e, cfg.env.episode_length)
    return env, wrap(env), wrap(judge)


def device_info(devices: int) -> dict:
    first = jax.devices()[0]
    return {"kind": first.device_kind, "platform": first.platform, "count": devices}


def setup(cfg: TrainConfig) -> Setup:
    """Builds the env and the programs for ``cfg`` (``check``ed already)."""
    cfg = dataclasses.replace(cfg, env=shaping_discount_of(cfg.env, cfg.ppo.discounting))
    local = distributed.local_devices(cfg)
    devices = local * jax.process_count()
    env, train_env, eval_env = environments(cfg)
    eval_envs = num_eval_envs(cfg)
    programs = ppo.make_programs(train_env, eval_env, cfg.ppo, num_envs=cfg.ppo.num_envs,
                                 num_eval_envs=eval_envs, num_eval_tasks=len(cfg.env.tasks) + 1,
                                 eval_episodes=cfg.eval_episodes, devices=devices)
    p = cfg.ppo
    needed = None if cfg.target_success is None else stop_rule.landings_needed(cfg.target_success,
                                                                             cfg.eval_episodes)
    return Setup(cfg, env, programs, distributed.is_lead(), devices, local,
                 p.batch_size * p.num_minibatches * p.unroll_length, eval_envs, needed)


def check_resumable(cfg: TrainConfig, run_dir: pathlib.Path) -> None:
    """ConfigError when ``cfg`` changes what the run's checkpoints hold."""
    try:
        saved = json.loads((run_dir / runfolder.CONFIG).read_text())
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


# --- Start ------------------------------------------------------------------------------------
def host(tree):
    """This process's share of a pmapped state, as numpy arrays (a leading device axis)."""
    return jax.tree.map(lambda x: np.stack([np.asarray(s.data)[0] for s in x.addressable_shards]), tree)


def init_keys(s: Setup) -> tuple[jax.Array, jax.Array]:
    """``programs.init``'s keys: one per local device (environments, exploration), and one
    for the networks, the same on every process."""
    global_key, local_key = jax.random.split(jax.random.PRNGKey(s.cfg.seed))
    return jax.random.split(jax.random.fold_in(local_key, jax.process_index()), s.local_devices), global_key


def template(s: Setup):
    """The shapes and dtypes of the loop state (no compile): what a checkpoint must hold."""
    return jax.eval_shape(s.programs.init, *init_keys(s))


def start(s: Setup, run_dir: pathlib.Path, say) -> tuple[ppo.LoopState, Book, bool]:
    """A fresh state from the seed, or the newest readable checkpoint's (``cfg.resume``);
    True where an evaluation is still to begin.

    On several hosts each process holds other environments, and only process 0's are in
    a checkpoint: a resumed multi-host run restores the learner and draws its environments,
    PRNG key and evaluation afresh (the evaluation begins with the restored policy).
    """
    keys = init_keys(s)
    if not s.cfg.resume:
        return s.programs.init(*keys), Book(), True
    try:
        saved, meta, path = checkpoints.load_latest(
            run_dir, template(s), lambda line: print(line, file=sys.stderr, flush=True))
    except checkpoints.CheckpointError as e:
        raise ConfigError(f"--resume {s.cfg.resume}: {e}") from None
    book = Book(**meta["book"])
    if jax.process_count() > 1:
        state = s.programs.init(*keys).replace(learner=ppo.to_devices(saved.learner))
        what = "learner restored, environments drawn afresh (several hosts)"
        begin = True  # nothing of an evaluation in flight was restored
    else:
        state = ppo.to_devices(saved)
        what = ("policy, value function, Adam state, normaliser, environments, evaluation in "
                "flight and PRNG key restored")
        begin = book.target_step is not None  # a run that ended at its target evaluates anew
    if s.lead:
        runfolder.keep_metrics(run_dir / runfolder.METRICS, book.metrics_rows)
    say(f"resuming {run_dir} from checkpoint {path.name} (step {book.step:,}): {what}")
    return state, book, begin


# --- The loop ---------------------------------------------------------------------------------
class Run:
    """One process's run of the loop: the state, the host's book and what it writes."""

    def __init__(self, s: Setup, run_dir: pathlib.Path, state, book: Book, report: progress.Progress,
                 clock: progress.CompileClock, writes):
        self.s, self.run_dir, self.state, self.book = s, run_dir, state, book
        self.report, self.clock, self.writes = report, clock, writes
        self.meta = export.policy_metadata(s.cfg, s.env)
        self.train_s = 0.0  # seconds of training steps in this process, compiling left out
        self.trained = 0  # env steps trained in this process
        self.checkpoint_s = 0.0  # seconds the loop spent on checkpoints (copies to host, waits)
        self.checkpointed = time.time()
        self.writer = checkpoints.Writer(run_dir) if s.lead else None
        self.compiling_calls = {"training_step": 0, "begin_evaluation": 0}  # > 1: built again

    def _call(self, name: str, program, *args):
        """``program(*args)``, counting the call under ``name`` if it built a program."""
        built = self.clock.built
        out = program(*args)
        self.compiling_calls[name] += self.clock.built > built
        return out

    def close(self) -> None:
        """Waits for the checkpoint write in flight, if any."""
        if self.writer is not None:
            self.writer.close()

    def begin_evaluation(self) -> None:
        self.state = self._call("begin_evaluation", self.s.programs.begin_evaluation, self.state)
        self.book.eval_step, self.book.eval_began_s = self.book.step, self.report.elapsed()

    def save_policy(self, params, step: int) -> None:
        if self.s.lead:
            with self.writes(self.book.step):
                export.save_policy(self.run_dir / runfolder.POLICY, params[0], params[1],
                                   {**self.meta, "env_steps": int(step)})

    def save_checkpoint(self, wait: bool = False) -> None:
        """Hands a host copy of the state to the checkpoint writer; training goes on while it
        writes. ``wait``: return once it is written (the run's last checkpoint)."""
        t = time.time()
        if self.s.lead:
            book = {**dataclasses.asdict(self.book), "elapsed_s": self.report.elapsed()}
            self.writer.submit(self.book.step, host(checkpoints.stored(self.state)), {"book": book})
            if wait:
                self.writer.wait()
        self.checkpointed = time.time()
        self.checkpoint_s += self.checkpointed - t

    def step(self, hyper, stop_request: bool) -> ppo.StepReport:
        """One training step; returns its report (the host waits for it)."""
        compiling = self.clock.total
        t = time.time()
        requests = np.full((self.s.local_devices,), stop_request)
        self.state, report = self._call("training_step", self.s.programs.step, self.state, hyper, requests)
        report = ppo.first(report)
        self.train_s += time.time() - t - (self.clock.total - compiling)
        self.book.step += self.s.steps_per_update
        self.trained += self.s.steps_per_update
        return report

    def verdicts(self, report: ppo.StepReport):
        """The training tasks' stop_rule verdicts (T,) so far; None without a target."""
        if self.s.landings_needed is None:
            return None
        t = len(self.s.cfg.env.tasks)
        return stop_rule.verdicts(report.evaluation["landed"][:t], report.evaluation_remaining[:t],
                                  self.s.landings_needed)

    def evaluation_over(self, report: ppo.StepReport) -> bool:
        """Its outcome is certain (``stop_rule.decided``; the unseen task is not waited
        on); without a target, every evaluation episode has ended."""
        verdicts = self.verdicts(report)
        if verdicts is None:
            return int(report.evaluation_running) == 0
        return stop_rule.decided(verdicts)

    def finished_evaluation(self, report: ppo.StepReport) -> bool:
        """Scores a finished evaluation, logs it, saves its policy; True if it reached the
        target. Then the next evaluation begins (unless the target ends the run)."""
        book, cfg = self.book, self.s.cfg
        row = progress.evaluation_scores(report.evaluation, len(cfg.env.tasks))
        verdicts = self.verdicts(report)
        if verdicts is not None:
            row.update({f"eval/task{i}/verdict": float(v) for i, v in enumerate(verdicts)})
            row["eval/tasks_passed"] = float(np.sum(verdicts == stop_rule.PASS))
            row["eval/landings_needed"] = float(self.s.landings_needed)
        seconds = self.report.elapsed() - book.eval_began_s
        row.update({"eval/seconds": seconds, "eval/seen_at_step": book.step,
                    "training/sps": self.trained / self.train_s if self.train_s else 0.0,
                    **{f"training/{k}": float(v) for k, v in report.losses.items()}})
        if self.s.lead:
            with self.writes(book.step):
                row_of_run = {"step": book.eval_step, "elapsed_s": round(self.report.elapsed(), 3), **row}
                runfolder.append_metrics(self.run_dir / runfolder.METRICS, row_of_run)
        book.metrics_rows += 1
        self.report.evaluation(book.step, book.eval_step, row, seconds)
        book.evaluations += 1
        self.save_policy(ppo.first(self.state.evaluation.policy), book.eval_step)
        if verdicts is not None and np.all(verdicts == stop_rule.PASS):
            book.target_step, book.target_s = book.eval_step, self.report.elapsed()
            return True
        self.begin_evaluation()
        return False


def loop(run: Run, stop: signals.StopRequest) -> int | None:
    """Training steps until the step budget, the target or a stop signal; returns the
    signal that stopped it (None otherwise)."""
    s, book = run.s, run.book
    hyper = ppo.hyper(s.cfg.ppo)
    first = True
    while book.step < s.cfg.ppo.num_timesteps:
        report = run.step(hyper, stop.requested)
        if first:
            book.target_step = book.target_s = None  # training on: a target is reached anew
            run.report.started(book.step, run.clock.summary())
            if not s.cfg.resume:  # the first evaluation began with the first step, not the compile
                book.eval_began_s = run.report.elapsed() - run.train_s
            first = False
        run.report.training(book.step, report.episodes, report.losses)
        if run.evaluation_over(report) and run.finished_evaluation(report):
            return None
        if bool(report.stop) or (stop.requested and jax.process_count() == 1):
            return stop.signum if stop.signum is not None else int(signal.SIGTERM)
        if s.cfg.checkpoint_every and time.time() - run.checkpointed >= s.cfg.checkpoint_every:
            run.save_checkpoint()
    return None


# --- Finish -----------------------------------------------------------------------------------
def summary(run: Run, started: float, stopped_by: int | None) -> dict:
    s, book, clock = run.s, run.book, run.clock
    cfg = s.cfg
    eval_share = s.num_eval_envs / (cfg.ppo.num_envs + s.num_eval_envs)
    return {
        "target_success": cfg.target_success,
        "target_reached": book.target_step is not None,
        "time_to_target_s": None if book.target_s is None else round(book.target_s, 2),
        "steps_to_target": book.target_step,
        "steps": book.step,
        "evaluations": book.evaluations,
        "wall_s": round(time.time() - started, 2),
        "compile_s": round(clock.total, 2),
        "train_s": round(run.train_s, 2),
        "eval_s": round(run.train_s * eval_share, 2),
        "eval_s_note": (f"evaluation episodes ride in the training batch: {s.num_eval_envs} of "
                        f"{cfg.ppo.num_envs + s.num_eval_envs} environments, that share of train_s"),
        "checkpoint_s": round(run.checkpoint_s, 2),
        "landings_needed": s.landings_needed,
        "eval_episodes": cfg.eval_episodes,
        "env_steps_per_s": round(run.trained / run.train_s, 1) if run.train_s else None,
        "programs_built": clock.programs,
        "compiling_calls": run.compiling_calls,
        "stopped_by": None if stopped_by is None else signal.Signals(stopped_by).name,
        "resumed": bool(cfg.resume),
        "device": device_info(s.devices),
        "num_envs": cfg.ppo.num_envs,
        "seed": cfg.seed,
        "versions": export.library_versions(),
    }


def finish(run: Run, started: float, stopped_by: int | None) -> dict:
    """Writes the final policy (the one that reached the target, else the last), a
    checkpoint, summary.json and report.png (a failed figure is a warning, not an error)."""
    book = run.book
    if book.target_step is None:  # else policy.npz holds the policy that reached it
        learner = ppo.first(run.state.learner)
        run.save_policy((learner.normalizer, learner.params.policy), book.step)
    run.save_checkpoint(wait=True)
    result = summary(run, started, stopped_by)
    if run.s.lead:
        with run.writes(book.step):
            files.write_json(run.run_dir / runfolder.SUMMARY, result)
        write_report(run.run_dir)
    return result


def open_folder(s: Setup, run_dir: pathlib.Path) -> None:
    """Before the first step: a resumed run's settings checked against its folder, the
    compile cache on, config.json written, an earlier run's files in the folder removed."""
    if s.cfg.resume:
        check_resumable(s.cfg, run_dir)
    cache.enable(s.cfg.compile_cache)
    if not s.lead:
        return
    files.write_json(run_dir / runfolder.CONFIG, dataclasses.asdict(s.cfg))
    if not s.cfg.resume:
        for name in (runfolder.METRICS, runfolder.SUMMARY, runfolder.REPORT):
            (run_dir / name).unlink(missing_ok=True)
        for _, old in checkpoints.listed(run_dir):
            old.unlink()


def announce(s: Setup, say) -> None:
    cfg = s.cfg
    target = ""
    if cfg.target_success is not None:
        target = "; " + stop_rule.describe(cfg.target_success, cfg.eval_episodes)
    say(f"training on {s.devices} {jax.default_backend()} device(s), {cfg.ppo.num_envs} envs + "
        f"{s.num_eval_envs} evaluation envs ({cfg.eval_episodes} per task, {cfg.eval_conditions} conditions), "
        f"up to {cfg.ppo.num_timesteps:,} steps{target}; compiling (a minute or more on a CPU)...")
    per_device = (cfg.ppo.num_envs + s.num_eval_envs) // s.devices
    warning = compat.cpu_lapack_warning(per_device, jax.default_backend())
    if warning and s.lead:
        print(warning, file=sys.stderr, flush=True)


@contextlib.contextmanager
def tensorboard(s: Setup, run_dir: pathlib.Path):
    """A TensorBoard writer into RUN_DIR/tensorboard when asked for (process 0), else None."""
    if not (s.cfg.tensorboard and s.lead):
        yield None
        return
    from tensorboardX import SummaryWriter

    writer = SummaryWriter(str(run_dir / "tensorboard"))
    try:
        yield writer
    finally:
        writer.close()


def farewell(run: Run, started: float, stopped_by: int | None, say) -> None:
    book, run_dir = run.book, run.run_dir
    if stopped_by is not None:
        print(f"{signal.Signals(stopped_by).name}: stopped at step {book.step:,}; policy and checkpoint "
              f"saved; continue with --resume {run_dir}", file=sys.stderr, flush=True)
        return
    reached = ""
    if book.target_step is not None:
        reached = (f"target reached by the policy of step {book.target_step:,} after "
                   f"{progress.format_duration(book.target_s)}; ")
    elif run.s.cfg.target_success is not None:
        reached = "target not reached; "
    say(f"done: {book.step:,} steps in {progress.format_duration(time.time() - started)} "
        f"({run.clock.summary()}); {reached}policy at {run_dir / runfolder.POLICY}")


def train(cfg: TrainConfig, stream=None, started: float | None = None) -> TrainResult:
    """Trains as ``cfg`` says and fills the run folder, printing progress to ``stream``
    (default: stdout); ``started``: the process's start (time.time(); default: now), from
    which times to target are counted.

    With ``cfg.resume`` it continues that run (its folder must be ``cfg.out``) from its
    newest readable checkpoint. Multi-host: ``jax.distributed.initialize`` comes first,
    every process trains its share of the environments, only process 0 writes.
    """
    started = time.time() if started is None else started
    stream = sys.stdout if stream is None else stream
    distributed.initialize(cfg)  # before anything starts a JAX backend
    out = pathlib.Path(cfg.out).expanduser()
    if cfg.resume and pathlib.Path(cfg.resume).expanduser().resolve() != out.resolve():
        raise ConfigError(f"--resume {cfg.resume} and --out {cfg.out} differ: a run continues in its own folder")
    check(cfg, jax.local_device_count(), jax.process_count(), jax.default_backend())
    lead = distributed.is_lead()
    run_dir = runfolder.prepare(cfg.out) if lead else out
    if not lead:
        print(f"process {jax.process_index()} of {jax.process_count()}: training on "
              f"{distributed.local_devices(cfg)} local {jax.default_backend()} device(s); process 0 "
              "writes the run folder and prints the progress", file=stream, flush=True)
        stream = open(os.devnull, "w")  # noqa: SIM115 -- closed with the process
    say = lambda text: print(text, file=stream, flush=True)
    with runfolder.Lock(run_dir) if lead else contextlib.nullcontext():
        s = setup(cfg)
        open_folder(s, run_dir)
        writes = lambda step: runfolder.writing(run_dir, step)
        with progress.CompileClock() as clock, signals.StopRequest() as stop, \
                jax.default_matmul_precision("highest"), tensorboard(s, run_dir) as writer:
            announce(s, say)
            state, book, fresh = start(s, run_dir, say)
            report = progress.Progress(cfg.ppo.num_timesteps, started, cfg.progress_seconds, stream,
                                       elapsed_offset=book.elapsed_s, writer=writer)
            run = Run(s, run_dir, state, book, report, clock, writes)
            try:
                if fresh:  # builds it before the first step, not at the first evaluation's end
                    run.begin_evaluation()
                stopped_by = loop(run, stop)
                result = finish(run, started, stopped_by)
            finally:
                run.close()
    farewell(run, started, stopped_by, say)
    learner = ppo.first(run.state.learner)
    return TrainResult(run_dir, (learner.normalizer, learner.params.policy, learner.params.value),
                       book.step, result, stopped_by)
