"""The training run, wired top to bottom: ``train(cfg)`` sets up, starts (or resumes), loops
over training steps until the target, the step budget or a stop signal, and finishes.

The stages, in the order they run: ``prepare.setup`` -> ``prepare.start``
(``programs.init`` or the newest readable checkpoint) -> ``loop`` (``programs.step``; a
finished evaluation is scored, logged and may end the run; checkpoints on a timer) ->
``finish`` (policy, checkpoint, summary.json, report.png). The PPO maths is
``training.ppo``; the set-up, the run folder, its checkpoints, progress lines and stop
requests each have their module.
"""

import contextlib
import dataclasses
import os
import pathlib
import signal
import sys
import time

import jax
import numpy as np

from mjx_landing import files, runtime
from mjx_landing.policy import export
from mjx_landing.task import scores
from mjx_landing.training import checkpoints, hosts, ppo, prepare, progress, run_folder, stop_request, stop_rule
from mjx_landing.training.config import ConfigError, TrainConfig
from mjx_landing.training.prepare import HostLedger, Setup
from mjx_landing.training.report import write_report as write_report_png
from mjx_landing.training.validation import check


class NonFiniteError(Exception):
    """Training went non-finite (a loss, the parameters); the message is one line, and the
    run folder keeps its last finite checkpoint and policy."""


def check_finite(what: str, tree, step: int, run_dir: pathlib.Path) -> None:
    """NonFiniteError unless every floating leaf of ``tree`` (host arrays) is finite."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        leaf = np.asarray(leaf)
        if np.issubdtype(leaf.dtype, np.floating) and not np.isfinite(leaf).all():
            raise NonFiniteError(f"training went non-finite at step {step:,} ({what}"
                                 f"{jax.tree_util.keystr(path)}); stopped, {run_dir} keeps its last "
                                 "finite checkpoint and policy")


@dataclasses.dataclass
class TrainResult:
    """What ``train`` returns: where the run is, what it learned and how it ended."""

    run_dir: pathlib.Path
    params: tuple  # (normaliser, policy, value) of the final learner
    steps: int
    summary: dict
    stopped_by: int | None  # the signal that stopped the run, if one did


# --- The loop ---------------------------------------------------------------------------------
class Trainer:
    """One process's training loop: the state, the host's ledger, and the steps, evaluations
    and writes that move them on."""

    def __init__(self, s: Setup, run_dir: pathlib.Path, state, ledger: HostLedger,
                 progress_lines: progress.Progress, clock: progress.CompileClock, writes):
        self.s, self.run_dir, self.state, self.ledger = s, run_dir, state, ledger
        self.progress, self.clock, self.writes = progress_lines, clock, writes
        self.meta = export.policy_metadata(s.cfg, s.env)
        self.train_s = 0.0  # seconds of training steps in this process, compiling left out
        self.trained = 0  # env steps trained in this process
        self.checkpoint_s = 0.0  # seconds the loop spent on checkpoints (copies to host, waits)
        self.checkpointed = time.time()
        self.writer = checkpoints.Writer(run_dir) if s.lead else None
        self.compiling_calls = {"training_step": 0, "begin_evaluation": 0}  # > 1: built again
        self.compiled = {}  # name -> its program compiled ahead (several processes)

    def _call(self, name: str, program, *args):
        """``program(*args)``, counting the call under ``name`` if it built a program."""
        built = self.clock.built
        if jax.process_count() > 1 and name not in self.compiled:
            # Every process compiles (into the compile cache), then they start it together.
            self.compiled[name] = program.compile(*args)
            hosts.barrier(f"{name} compiled")
        out = program(*args)
        self.compiling_calls[name] += self.clock.built > built
        return out

    def close(self) -> None:
        """Waits for the checkpoint write in flight, if any."""
        if self.writer is not None:
            self.writer.close()

    def begin_evaluation(self) -> None:
        """The next snapshot's evaluation, or after a pass short of the confirmations asked
        (``ledger.passes``), that snapshot's again on episodes of its own."""
        draw = np.int32(self.ledger.passes)
        self.state = self._call("begin_evaluation", self.s.programs.begin_evaluation, self.state, draw)
        if not draw:
            self.ledger.eval_step = self.ledger.step
        self.ledger.eval_began_s = self.progress.elapsed()

    def save_policy(self, params, step: int) -> None:
        if self.s.lead:
            params = jax.device_get(params)
            check_finite("policy", params, step, self.run_dir)
            with self.writes(self.ledger.step):
                export.save_policy(self.run_dir / run_folder.POLICY, params[0], params[1],
                                   {**self.meta, "env_steps": int(step)})

    def save_checkpoint(self, wait: bool = False) -> None:
        """Hands a host copy of the state to the checkpoint writer; training goes on while it
        writes. ``wait``: return once it is written (the run's last checkpoint)."""
        t = time.time()
        if self.s.lead:
            ledger = {**dataclasses.asdict(self.ledger), "elapsed_s": self.progress.elapsed()}
            kept = ppo.to_host(checkpoints.stored(self.state))
            check_finite("learner", kept.learner, self.ledger.step, self.run_dir)
            self.writer.submit(self.ledger.step, kept, {"book": ledger})
            if wait:
                self.writer.wait()
        self.checkpointed = time.time()
        self.checkpoint_s += self.checkpointed - t

    def step(self, hyper, stop_request: bool) -> ppo.StepReport:
        """One training step; returns its ``StepReport`` (the host waits for it)."""
        compiling = self.clock.total
        t = time.time()
        requests = np.full((self.s.local_devices,), stop_request)
        self.state, step_report = self._call("training_step", self.s.programs.step, self.state, hyper, requests)
        step_report = ppo.first_replica(step_report)
        self.train_s += time.time() - t - (self.clock.total - compiling)
        self.ledger.step += self.s.steps_per_update
        self.trained += self.s.steps_per_update
        return step_report

    def verdicts(self, step_report: ppo.StepReport):
        """The training tasks' stop_rule verdicts (T,) so far; None without a target."""
        if self.s.landings_needed is None:
            return None
        t = len(self.s.cfg.env.tasks)
        return stop_rule.verdicts(step_report.evaluation["landed"][:t], step_report.evaluation_remaining[:t],
                                  self.s.landings_needed)

    def evaluation_over(self, step_report: ppo.StepReport, verdicts) -> bool:
        """Its outcome is certain (``stop_rule.decided`` of ``verdicts``, from
        ``self.verdicts``; the unseen task is not waited on); without a target, every
        evaluation episode has ended."""
        if verdicts is None:
            return int(step_report.evaluation_running) == 0
        return stop_rule.decided(verdicts)

    def finished_evaluation(self, step_report: ppo.StepReport, verdicts) -> bool:
        """Scores a finished evaluation with its ``verdicts``, logs it, saves its policy;
        True if it reached the target. Then the next evaluation begins (unless the target
        ends the run)."""
        ledger, cfg = self.ledger, self.s.cfg
        row, reached = scores.evaluation_scores(step_report.evaluation, len(cfg.env.tasks)), False
        if verdicts is not None:
            ledger.passes, reached = stop_rule.streak(verdicts, ledger.passes, cfg.target_confirmations)
            row.update({f"eval/task{i}/verdict": float(v) for i, v in enumerate(verdicts)})
            row["eval/tasks_passed"] = float(np.sum(verdicts == stop_rule.PASS))
            row["eval/landings_needed"] = float(self.s.landings_needed)
            row["eval/passes_in_row"] = float(ledger.passes)
            row["eval/confirmations"] = float(cfg.target_confirmations)
        seconds = self.progress.elapsed() - ledger.eval_began_s
        row.update({"eval/seconds": seconds, "eval/seen_at_step": ledger.step,
                    "training/sps": self.trained / self.train_s if self.train_s else 0.0,
                    "training/learning_rate": ppo.learning_rate(cfg.ppo, ledger.eval_step),
                    **{f"training/{k}": float(v) for k, v in step_report.losses.items()}})
        if self.s.lead:
            with self.writes(ledger.step):
                row_of_run = {"step": ledger.eval_step, "elapsed_s": round(self.progress.elapsed(), 3), **row}
                run_folder.append_metrics(self.run_dir / run_folder.METRICS, row_of_run)
        ledger.metrics_rows += 1
        self.save_policy(ppo.first_replica(self.state.evaluation.policy), ledger.eval_step)
        self.progress.evaluation(ledger.step, ledger.eval_step, row, seconds)  # once its policy is on disk
        ledger.evaluations += 1
        if reached:
            ledger.target_step, ledger.target_s = ledger.eval_step, self.progress.elapsed()
            return True
        self.begin_evaluation()
        return False


def loop(trainer: Trainer, stop: stop_request.StopRequest) -> int | None:
    """Training steps until the step budget, the target or a stop signal; returns the
    signal that stopped it (None otherwise)."""
    s, ledger = trainer.s, trainer.ledger
    first = True
    while ledger.step < s.cfg.ppo.num_timesteps:
        step_report = trainer.step(ppo.hyper(s.cfg.ppo, ledger.step), stop.requested)
        if first:
            stop.stepping = True  # compiled: a first signal now stops after a step
            ledger.target_step = ledger.target_s = None  # training on: a target is reached anew
            trainer.progress.started(ledger.step, trainer.clock.summary())
            if not s.cfg.resume:  # the first evaluation began with the first step, not the compile
                ledger.eval_began_s = trainer.progress.elapsed() - trainer.train_s
            first = False
        trainer.progress.training(ledger.step, step_report.episodes, step_report.losses)
        check_finite("loss ", step_report.losses, ledger.step, trainer.run_dir)
        verdicts = trainer.verdicts(step_report)
        if trainer.evaluation_over(step_report, verdicts) and trainer.finished_evaluation(step_report, verdicts):
            return None
        if bool(step_report.stop) or (stop.requested and jax.process_count() == 1):
            return stop.signum if stop.signum is not None else int(signal.SIGTERM)
        if s.cfg.checkpoint_every and time.time() - trainer.checkpointed >= s.cfg.checkpoint_every:
            trainer.save_checkpoint()
    return None


# --- Finish -----------------------------------------------------------------------------------
def summary(trainer: Trainer, started: float, stopped_by: int | None) -> dict:
    s, ledger, clock = trainer.s, trainer.ledger, trainer.clock
    cfg = s.cfg
    eval_share = s.num_eval_envs / (cfg.ppo.num_envs + s.num_eval_envs)
    return {
        "target_success": cfg.target_success, "target_margin": cfg.target_margin,
        "target_confirmations": cfg.target_confirmations,
        "target_reached": ledger.target_step is not None,
        "time_to_target_s": None if ledger.target_s is None else round(ledger.target_s, 2),
        "steps_to_target": ledger.target_step,
        "steps": ledger.step,
        "evaluations": ledger.evaluations,
        "wall_s": round(time.time() - started, 2),
        "compile_s": round(clock.total, 2),
        "train_s": round(trainer.train_s, 2),
        "eval_s": round(trainer.train_s * eval_share, 2),
        "eval_s_note": (f"evaluation episodes ride in the training batch: {s.num_eval_envs} of "
                        f"{cfg.ppo.num_envs + s.num_eval_envs} environments, that share of train_s"),
        "checkpoint_s": round(trainer.checkpoint_s, 2),
        "landings_needed": s.landings_needed,
        "eval_episodes": cfg.eval_episodes,
        "env_steps_per_s": round(trainer.trained / trainer.train_s, 1) if trainer.train_s else None,
        "programs_built": clock.programs,
        "compiling_calls": trainer.compiling_calls,
        "stopped_by": None if stopped_by is None else signal.Signals(stopped_by).name,
        "resumed": bool(cfg.resume),
        "device": prepare.device_info(s.devices),
        "num_envs": cfg.ppo.num_envs,
        "seed": cfg.seed,
        "versions": runtime.library_versions(),
    }


def finish(trainer: Trainer, started: float, stopped_by: int | None) -> dict:
    """Writes the final policy (the one that reached the target, else the last), a
    checkpoint, summary.json and report.png (a failed figure is a warning, not an error)."""
    ledger = trainer.ledger
    if ledger.target_step is None:  # else policy.npz holds the policy that reached it
        learner = ppo.first_replica(trainer.state.learner)
        trainer.save_policy((learner.normalizer, learner.params.policy), ledger.step)
    trainer.save_checkpoint(wait=True)
    result = summary(trainer, started, stopped_by)
    if trainer.s.lead:
        with trainer.writes(ledger.step):
            files.write_json(trainer.run_dir / run_folder.SUMMARY, result)
        write_report_png(trainer.run_dir)
    return result


def announce(s: Setup, say) -> None:
    cfg = s.cfg
    target = ""
    if cfg.target_success is not None:
        target = "; " + stop_rule.describe(cfg.target_success, cfg.eval_episodes, cfg.target_margin,
                                           cfg.target_confirmations)
    say(f"training on {s.devices} {jax.default_backend()} device(s), {cfg.ppo.num_envs} envs + "
        f"{s.num_eval_envs} evaluation envs ({cfg.eval_episodes} per task, {cfg.eval_conditions} conditions), "
        f"up to {cfg.ppo.num_timesteps:,} steps{target}")
    say("compiling the training program: about 2-6 min on a CPU the first time (under a minute "
        "for --preset smoke), read from the compile cache after")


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


def farewell(trainer: Trainer, started: float, stopped_by: int | None, say) -> None:
    ledger, run_dir = trainer.ledger, trainer.run_dir
    if stopped_by is not None:
        print(f"{signal.Signals(stopped_by).name}: stopped at step {ledger.step:,}; policy and checkpoint "
              f"saved; continue with --resume {run_dir}", file=sys.stderr, flush=True)
        return
    reached = ""
    if ledger.target_step is not None:
        reached = (f"target reached by the policy of step {ledger.target_step:,} after "
                   f"{progress.format_duration(ledger.target_s)}; ")
    elif trainer.s.cfg.target_success is not None:
        reached = "target not reached; "
    say(f"done: {ledger.step:,} steps in {progress.format_duration(time.time() - started)} "
        f"({trainer.clock.summary()}); {reached}policy at {run_dir / run_folder.POLICY}")


def _take_folder(cfg: TrainConfig, lead: bool, latest: bool):
    """The run folder checked (nothing written on refusal), created and locked; a context
    manager yielding (run_dir, lock or None)."""
    out = pathlib.Path(cfg.out).expanduser()
    if cfg.resume and pathlib.Path(cfg.resume).expanduser().resolve() != out.resolve():
        raise ConfigError(f"--resume {cfg.resume} and --out {cfg.out} differ: a run continues in its own folder")
    if not lead:
        return out, contextlib.nullcontext()
    run_folder.check_out(cfg.out, bool(cfg.resume), cfg.overwrite)
    run_dir = run_folder.prepare(cfg.out)
    if latest:
        run_folder.point_latest(run_dir)
    return run_dir, run_folder.Lock(run_dir)


def _stop_request(stop: stop_request.StopRequest | None):
    """The caller's stop request, or one of this run's (a first signal stops after a step)."""
    if stop is not None:
        return contextlib.nullcontext(stop)
    own = stop_request.StopRequest()
    own.stepping = True
    return own


def train(cfg: TrainConfig, stream=None, started: float | None = None, latest: bool = False,
          stop: stop_request.StopRequest | None = None) -> TrainResult:
    """Trains as ``cfg`` says and fills the run folder, printing progress to ``stream``
    (default: stdout); ``started``: the process's start (time.time(); default: now), from
    which times to target are counted. ``cfg.out`` None: a new folder under runs/, which
    ``latest`` (also set then) makes runs/latest point at. ``stop``: the stop request the
    loop honours (default: one installed here, in the main thread).

    With ``cfg.resume`` it continues that run (its folder must be ``cfg.out``) from its
    newest readable checkpoint. Every check (settings, folder, a resumed run's checkpoint)
    comes before the first write into the folder. Multi-host: ``jax.distributed.initialize``
    comes first, every process trains its share of the environments, only process 0 writes.
    """
    started = time.time() if started is None else started
    stream = sys.stdout if stream is None else stream
    if cfg.out is None:
        cfg, latest = dataclasses.replace(cfg, out=run_folder.fresh_name("run", cfg.seed)), True
    hosts.initialize(cfg)  # before anything starts a JAX backend
    if stop is not None and jax.process_count() > 1:  # processes stop together, after a step:
        stop.stepping = True  # one ending at once would leave the others in a collective
    check(cfg, jax.local_device_count(), jax.process_count(), jax.default_backend())
    lead = hosts.is_lead()
    run_dir, lock = _take_folder(cfg, lead, latest)
    if not lead:
        print(f"process {jax.process_index()} of {jax.process_count()}: training on "
              f"{hosts.local_devices(cfg)} local {jax.default_backend()} device(s); process 0 "
              "writes the run folder and prints the progress", file=stream, flush=True)
        stream = open(os.devnull, "w")  # noqa: SIM115 -- closed with the process
    with lock as held:
        cleanup = run_folder.abort_cleanup(run_dir, held, bool(cfg.resume)) if lead else None
        if stop is not None:  # a stop at once while the environments and programs are built
            stop.on_abort = cleanup
        s = prepare.setup(cfg)
        resumed = prepare.open_folder(s, run_dir, held if lead else None)
        with run_folder.console_log(run_dir, stream, lead) as stream, _stop_request(stop) as stop:
            stop.on_abort = cleanup
            trainer, stopped_by, result = _run(s, run_dir, resumed, stream, started, stop)
            farewell(trainer, started, stopped_by, lambda text: print(text, file=stream, flush=True))
    learner = ppo.first_replica(trainer.state.learner)
    return TrainResult(run_dir, (learner.normalizer, learner.params.policy, learner.params.value),
                       trainer.ledger.step, result, stopped_by)


def _run(s: Setup, run_dir: pathlib.Path, resumed, stream, started: float, stop):
    """Compiles, starts, loops and finishes: (trainer, the signal that stopped it, summary)."""
    say = lambda text: print(text, file=stream, flush=True)
    writes = lambda step: run_folder.writing(run_dir, step)
    with progress.CompileClock() as clock, jax.default_matmul_precision("highest"), \
            tensorboard(s, run_dir) as writer:
        announce(s, say)
        state, ledger, fresh = prepare.start(s, run_dir, say, resumed)
        progress_lines = progress.Progress(s.cfg.ppo.num_timesteps, started, s.cfg.progress_seconds,
                                           stream, elapsed_offset=ledger.elapsed_s, writer=writer)
        trainer = Trainer(s, run_dir, state, ledger, progress_lines, clock, writes)
        try:
            if fresh:  # builds it before the first step, not at the first evaluation's end
                trainer.begin_evaluation()
            stopped_by = loop(trainer, stop)
            result = finish(trainer, started, stopped_by)
        finally:
            trainer.close()
    return trainer, stopped_by, result
