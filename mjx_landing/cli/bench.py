"""``mjx-landing-bench``: throughput of the raw MJX scene, the landing environment and PPO
training, and the time to a target (one JSON line per figure on stdout; progress on
stderr). Figures and flags: ``docs/performance.md``."""

import argparse
import contextlib
import dataclasses
import importlib.util
import signal
import sys

from mjx_landing import files, runtime
from mjx_landing.cli import parse
from mjx_landing.training import stop_request
from mjx_landing.training.config import PRESETS, num_eval_envs

CPU_SAFE_FLAGS = "--num-envs 96 --eval-episodes 4"
"""Flags whose batch per device stays within runtime.LAPACK_SAFE_BATCH, the train figure's
evaluation environments included."""

FIGURES = ("raw", "raw-warp", "env", "train", "time-to-target")  # here, not in bench/: checked before JAX
DEFAULT_NUM_ENVS = (2048, 8192, 32768)
MAX_COUNT = 2**31 - 1
MAX_SEED = 2**32 - 1


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="mjx-landing-bench",
        description="Throughput of the raw MJX scene, the landing env and Brax PPO training "
        "(one JSON line per figure on stdout).",
    )
    parser.add_argument("--num-envs", type=int, nargs="+", default=list(DEFAULT_NUM_ENVS),
                        help="batch sizes (total over devices); default: %(default)s")
    parser.add_argument("--figures", nargs="+", choices=FIGURES, default=["raw", "env", "train"],
                        help="figures to measure; default: raw env train (raw-warp: raw on MJX's "
                        "Warp back-end, needs warp-lang)")
    parser.add_argument("--steps", type=int, default=10,
                        help="timed calls per raw/env figure, after one warm-up call; default: %(default)s")
    parser.add_argument("--scan-length", type=int, default=10,
                        help="env steps per jitted call in the env figure; the raw figure scans "
                        "the same number of physics steps (x control_steps x substeps); default: %(default)s")
    parser.add_argument("--train-timesteps", type=int, default=10_000_000,
                        help="PPO num_timesteps (env steps) for the train figure; every epoch has at "
                        "least one training step, so more may run; default: %(default)s")
    parser.add_argument("--unrolls-per-update", type=int, default=1,
                        help="k in batch_size x num_minibatches = num_envs x k; default: %(default)s")
    parser.add_argument("--eval-episodes", type=int, default=None,
                        help="evaluation episodes per task stepped beside training (default: the preset's)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="time-to-target: seeds, one train.py run each; default: %(default)s")
    parser.add_argument("--train-args", default="",
                        help="time-to-target: further train.py flags, e.g. \"--num-envs 2048\"")
    parser.add_argument("--cold", action="store_true",
                        help="time-to-target: each run compiles into an empty cache of its own")
    parser.add_argument("--keep", default=None,
                        help="time-to-target: copy each run folder (no checkpoints; with "
                             "train.log, its output) into KEEP/seed<N>")
    parser.add_argument("--preset", default="default", choices=sorted(PRESETS),
                        help="config preset the env and PPO settings come from; default: %(default)s")
    parser.add_argument("--devices", type=int, nargs="+", default=None,
                        help="local device count(s) to measure, each in turn (default: all local "
                        "devices); raw/env shard the batch over them, train passes it to "
                        "training.train; several counts add train_scaling lines")
    parser.add_argument("--matmul-precision", default="highest",
                        choices=("default", "high", "highest"),
                        help="jax.default_matmul_precision for raw/env (training: highest, its SGD the "
                        "preset's sgd_precision); "
                        "default: %(default)s")
    parser.add_argument("--compile-cache", default="",
                        help="JAX persistent compile cache for the train figure ('' = off, so that "
                        "compile_s is a real compile); default: off")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also append the JSON lines to this file")
    parser.add_argument("--profile", default=None, metavar="DIR",
                        help="write a JAX profiler trace of the whole measurement into DIR (open it "
                        "with TensorBoard's profile plugin or xprof; Perfetto reads its trace.json.gz); "
                        "the profiler slows the figures, so their lines say profiler_trace; "
                        "time-to-target's train.py runs are processes of their own, not traced")
    parser.error = lambda message: sys.exit(parse.fail(f"{message} (see {parser.prog} --help)"))
    args = parser.parse_args(argv)
    check_inputs(args, parser.error)
    return args


def check_inputs(args, error) -> None:
    """``error(message)`` for values no measurement can use (before JAX is imported)."""
    for name in ("steps", "scan_length", "train_timesteps", "unrolls_per_update"):
        if not 1 <= getattr(args, name) <= MAX_COUNT:
            error(f"--{name.replace('_', '-')} must be from 1 to {MAX_COUNT:,}, got {getattr(args, name)}")
    if any(not 1 <= n <= MAX_COUNT for n in args.num_envs):
        error("--num-envs must be positive")
    if args.eval_episodes is not None and not 1 <= args.eval_episodes <= MAX_COUNT:
        error(f"--eval-episodes must be at least 1, got {args.eval_episodes}")
    if any(not 0 <= s <= MAX_SEED for s in [args.seed, *args.seeds]):
        error(f"--seed and --seeds must be integers from 0 to {MAX_SEED} (2**32 - 1)")
    if args.devices is not None and any(n < 1 for n in args.devices):
        error(f"--devices must be at least 1, got {' '.join(map(str, args.devices))}")
    if args.devices is not None and len(set(args.devices)) != len(args.devices):
        error("--devices lists a count twice")
    if "raw-warp" in args.figures and importlib.util.find_spec("warp") is None:
        error("the raw-warp figure needs MJX's Warp back-end: pip install 'mjx_landing[warp]' (warp-lang)")
    for flag, path in (("--out", args.out), ("--keep", args.keep), ("--profile", args.profile)):
        if path is None:
            continue
        why = files.writable_output(path, is_dir=flag != "--out")  # a folder as --out: "is a folder"
        if why:
            error(f"{flag}: {why}")


def check_devices(args, error) -> None:
    """``error(message)`` unless every --devices count is visible (needs JAX)."""
    import jax

    if args.devices is None:
        args.devices = [jax.local_device_count()]
    if not all(n <= jax.local_device_count() for n in args.devices):
        error(f"--devices must be between 1 and {jax.local_device_count()} "
              f"(the {jax.default_backend()} devices visible), got {' '.join(map(str, args.devices))}")
    if "raw-warp" in args.figures and args.devices != [1]:
        error("the raw-warp figure runs on one device: add --devices 1")


def lapack_refusal(args) -> str | None:
    """The one-line refusal when a figure's batch per device would risk jax 0.10's CPU
    LAPACK deadlock (a benchmark that hangs measures nothing); None when every batch is safe."""
    import jax

    figures = set(args.figures) - {"time-to-target"}
    if not figures:
        return None
    eval_envs = 0
    if "train" in figures:
        base = PRESETS[args.preset]
        eval_envs = num_eval_envs(dataclasses.replace(base, eval_episodes=args.eval_episodes or base.eval_episodes))
    devices = args.devices or [jax.local_device_count()]  # None until check_devices
    per_device = (max(args.num_envs) + eval_envs) // min(devices)
    return runtime.cpu_lapack_refusal(per_device, jax.default_backend(),
                                      f"mjx-landing-bench {CPU_SAFE_FLAGS}")


def main(argv=None) -> int:
    """0 when every figure is printed (an out-of-memory one as an error line), 2 for a bad
    command line, 130 / 143 after SIGINT / SIGTERM (at once, whatever runs)."""
    args = parse_args(argv)
    with stop_request.StopRequest(what="the figures printed before this line stand; the one in "
                                       "progress is dropped"):
        return stop_request.run_in_thread(lambda: _measure(args))


def _profiler(trace_dir: str):
    """``jax.profiler.trace`` into ``trace_dir`` without the Python tracer: its event per
    Python call (millions in a training run) slows the figures and crowds the device's
    kernels out of the trace viewer's export (a 64 MB trace.json.gz of a short H100 run
    kept 777 GPU events)."""
    import jax

    options = jax.profiler.ProfileOptions()
    options.python_tracer_level = 0
    return jax.profiler.trace(trace_dir, profiler_options=options)


def _measure(args) -> int:
    runtime.import_mjx()  # stdout is for JSON lines: MJX's missing-Warp notice stays off it
    from mjx_landing.bench import sweep

    try:
        check_devices(args, lambda message: (_ for _ in ()).throw(parse.UsageError(message)))
    except parse.UsageError as e:
        return parse.fail(f"{e} (see mjx-landing-bench --help)")
    refusal = lapack_refusal(args)
    if refusal:
        return parse.fail(refusal)
    try:
        with _profiler(args.profile) if args.profile else contextlib.nullcontext():
            status = sweep.sweep(args)
        if args.profile:
            sweep.log(f"profiler trace in {args.profile}/plugins/profile/ (tensorboard --logdir {args.profile})")
        return status
    except (KeyboardInterrupt, stop_request.StopNow):  # Ctrl-C, also inside the train figure
        sweep.log("interrupted: the figures printed before this line stand; the one in progress is dropped")
        return stop_request.exit_status(signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
