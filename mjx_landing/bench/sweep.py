"""The throughput benchmark's sweep (``mjx-landing-bench``): every figure at every batch and
device count, one JSON line each.

Prints one JSON line per figure on stdout (progress and Brax's logging go to stderr):

- ``raw``: ``mjx.step`` of the scene alone (no controller, no env), rotors at hover
  thrust, ``jit(vmap)`` over a batch with a ``lax.scan`` of physics steps per call:
  physics steps/s.
- ``raw-warp``: the same on MJX's Warp back-end (needs ``warp-lang``; one device), and
  ``warp_over_raw``: its rate over ``raw``'s at the same batch.
- ``env``: the training environment (``LandingEnv`` under ``wrappers.wrap_for_training``:
  PID, drive, reward, termination, auto-reset) stepped with random actions in a
  ``lax.scan``: physics steps/s, with control and env steps/s alongside.
- ``env_over_raw``: env physics steps/s / raw physics steps/s at the same batch.
- ``train``: PPO training (``training.loop.train``) env steps/s, compiling left out, and
  ``train_compile``: the seconds spent building its programs.
- ``train_over_env``: training env steps/s / env-alone env steps/s at the same batch.
- ``time_to_target`` (``--figures time-to-target``): ``mjx-landing-train`` once per ``--seeds``
  seed, each a subprocess as a user runs it; each seed's summary.json figures, then
  ``time_to_target_median``.
- ``train_scaling`` (with ``--devices`` listing several counts): each count's ``train``
  rate over that of the first count, at the same batch (e.g. ``--devices 1 2``: the
  2-device speed-up).

Every figure is measured for each ``--devices`` count in turn (default: all local
devices), the batch split evenly over them.

Vocabulary (docs/performance.md): a physics step is one ``mjx.step`` of one
environment, a control step 0.02 s (one PID evaluation and its physics steps), an env step
one policy step (0.2 s = 10 control steps). Every line names its unit, batch, device(s)
and library versions. Nothing here sets environment variables: XLA flags are the caller's
(docs/performance.md).
"""

import datetime
import gc
import json
import os
import statistics
import subprocess

import jax

from mjx_landing import runtime
from mjx_landing.bench.throughput import (  # bench's one way into training
    PRESETS,
    ConfigError,
    batch_sharding,
    bench_env,
    bench_raw,
    bench_time_to_target,
    bench_train,
    log,
)
from mjx_landing.task.config import physics_steps_per_env_step

UNITS = {"raw": "physics steps/s", "raw-warp": "physics steps/s", "env": "physics steps/s",
         "train": "env steps/s", "time-to-target": "s"}


# --- Helpers -----------------------------------------------------------------------------
def is_out_of_memory(error: BaseException) -> bool:
    """True for XLA's RESOURCE_EXHAUSTED (device or host allocation failed)."""
    text = f"{type(error).__name__}: {error}"
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=os.path.dirname(os.path.abspath(__file__)),
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


class Reporter:
    """Writes JSON lines to stdout and, optionally, appends them to a file."""

    def __init__(self, out: str | None, devices_used: int, profile: str | None = None):
        self.out = out
        self.profile = profile  # a profiled figure is slower: its line says where the trace went
        first = jax.devices()[0]
        self.common = {
            "device": {"kind": first.device_kind, "platform": first.platform},
            "versions": runtime.library_versions(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "compiler_options": runtime.COMPILER_OPTIONS,
            "commit": _git_commit(),
        }
        self.devices_used = devices_used

    def emit(self, figure: str, num_envs: int, value, unit: str, devices: int | None = None,
             **extra) -> dict:
        row = {
            "figure": figure,
            "device": self.common["device"],
            "devices": self.devices_used if devices is None else devices,
            "num_envs": num_envs,
            "value": value,
            "unit": unit,
            "versions": self.common["versions"],
            **extra,
            **({"profiler_trace": self.profile} if self.profile else {}),
            "xla_flags": self.common["xla_flags"],
            "compiler_options": self.common["compiler_options"],
            "commit": self.common["commit"],
            "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }
        line = json.dumps(row)
        print(line, flush=True)
        if self.out:
            with open(self.out, "a") as f:
                f.write(line + "\n")
        return row


def _free() -> None:
    gc.collect()
    jax.clear_caches()


def measure(figure: str, args, base_cfg, env_cfg, num_envs: int, n_dev: int, sharding) -> dict:
    """One figure at one batch and device count: its result dict (``value``, ``unit``, ...)."""
    if figure == "train":
        return {**bench_train(base_cfg, num_envs, args, n_dev), "matmul_precision": "highest",
                "sgd_precision": base_cfg.ppo.sgd_precision}
    physics_per_env_step = physics_steps_per_env_step(env_cfg)
    with jax.default_matmul_precision(args.matmul_precision):
        if figure in ("raw", "raw-warp"):
            res = bench_raw(env_cfg, num_envs, args.steps, args.scan_length * physics_per_env_step, sharding,
                            impl="warp" if figure == "raw-warp" else "jax")
        else:
            res = bench_env(env_cfg, num_envs, args.steps, args.scan_length, sharding, args.seed)
    return {**res, "matmul_precision": args.matmul_precision}


def failed(report, figure: str, num_envs: int, error: BaseException | str) -> None:
    """The line of a figure that could not be measured: a configuration it rejects or an
    XLA out-of-memory (anything else stops the sweep)."""
    if isinstance(error, BaseException) and not isinstance(error, ConfigError):
        if not is_out_of_memory(error):
            raise error
        detail = str(error).splitlines()[0][:300]
        log(f"{figure} @ {num_envs}: out of memory: {detail}")
        report.emit(figure, num_envs, None, UNITS[figure], error="out of memory", detail=detail)
    else:
        report.emit(figure, num_envs, None, UNITS[figure], error=str(error))
    _free()


def ratios(report, num_envs: int, rates: dict, figures, env_cfg) -> None:
    """The ratios of one batch's figures: env over raw, Warp over raw, training over env."""
    if "env" in rates and "train" in rates:
        env_sps = rates["env"] / physics_steps_per_env_step(env_cfg)
        report.emit("train_over_env", num_envs, rates["train"] / env_sps,
                    "ratio of env steps/s (training / env alone)", train_env_steps_per_s=rates["train"],
                    env_env_steps_per_s=env_sps,
                    note="training also steps the evaluation's episodes beside the batch")
    if "raw" in figures and "env" in figures:
        unit = "ratio of physics steps/s (env / raw)"
        if "raw" in rates and "env" in rates:
            report.emit("env_over_raw", num_envs, rates["env"] / rates["raw"], unit,
                        env_physics_steps_per_s=rates["env"], raw_physics_steps_per_s=rates["raw"])
        else:
            report.emit("env_over_raw", num_envs, None, unit, error="raw or env figure missing")
    if "raw" in rates and "raw-warp" in rates:
        report.emit("warp_over_raw", num_envs, rates["raw-warp"] / rates["raw"],
                    "ratio of physics steps/s (Warp back-end / JAX back-end)",
                    warp_physics_steps_per_s=rates["raw-warp"], raw_physics_steps_per_s=rates["raw"])


def scaling(report, args, train_rates: dict) -> None:
    """Each further device count's training rate over the first count's, per batch."""
    base = args.devices[0]
    for num_envs in args.num_envs:
        for n_dev in args.devices[1:]:
            rate, ref = train_rates.get((num_envs, n_dev)), train_rates.get((num_envs, base))
            extra = {"train_env_steps_per_s": rate, "reference_devices": base,
                     "reference_train_env_steps_per_s": ref}
            unit = f"x the {base}-device train rate"
            if rate is None or ref is None:
                report.emit("train_scaling", num_envs, None, unit, devices=n_dev,
                            error="a train figure is missing", **extra)
                continue
            report.emit("train_scaling", num_envs, rate / ref, unit, devices=n_dev, ideal=n_dev / base,
                        efficiency=(rate / ref) / (n_dev / base), **extra)


def time_to_target(report, args) -> None:
    """Each seed's summary.json figures as its run ends, then their median (None unless
    every seed reached it)."""
    rows = []
    for row in bench_time_to_target(args):
        rows.append(row)
        report.emit("time_to_target", row.get("num_envs"), row.get("time_to_target_s"), "s",
                    devices=row.get("device", {}).get("count"),  # the run's, not the sweep's
                    **{k: v for k, v in row.items() if k not in ("num_envs", "device", "versions")})
    reached = [r["time_to_target_s"] for r in rows if r.get("target_reached")]
    report.emit("time_to_target_median", rows[0].get("num_envs") if rows else None,
                statistics.median(reached) if rows and len(reached) == len(rows) else None, "s",
                seeds=args.seeds, reached=len(reached), cold_cache=bool(args.cold),
                per_seed=[r.get("time_to_target_s") for r in rows], train_args=args.train_args)


def sweep(args) -> int:
    """Measures every figure of ``args`` at every batch and device count, printing each
    line, then the ratios, the device scaling and the time to target."""
    base_cfg = PRESETS[args.preset]
    env_cfg = base_cfg.training_env
    report = Reporter(args.out, args.devices[0], profile=args.profile)
    log(f"{' / '.join(map(str, args.devices))} x {jax.devices()[0].device_kind} "
        f"({jax.default_backend()}), figures {args.figures}, num_envs {args.num_envs}")
    train_rates = {}  # (num_envs, devices) -> train env steps/s
    for n_dev in args.devices:
        sharding = batch_sharding(n_dev)
        report.devices_used = n_dev
        for num_envs in args.num_envs:
            rates = {}
            for figure in (f for f in args.figures if f != "time-to-target"):
                if figure in ("raw", "raw-warp", "env") and num_envs % n_dev:
                    failed(report, figure, num_envs, f"num_envs not divisible by {n_dev} devices")
                    continue
                log(f"{figure} @ {num_envs} envs on {n_dev} device(s): compiling first (a minute or "
                    "more on a CPU the first time; the train figure prints its own compile lines) ...")
                try:
                    res = measure(figure, args, base_cfg, env_cfg, num_envs, n_dev, sharding)
                except Exception as e:  # noqa: BLE001 -- failed() re-raises all but OOM and config errors
                    failed(report, figure, num_envs, e)
                    continue
                value, unit, devices = res.pop("value"), res.pop("unit"), res.pop("devices", None)
                if "warmup_s" in res:
                    log(f"compiled and warmed up in {res['warmup_s']:.1f} s")
                report.emit(figure, num_envs, value, unit, devices=devices, **res)
                rates[figure] = value
                if figure == "train":
                    train_rates[(num_envs, n_dev)] = value
                    report.emit("train_compile", num_envs, res.get("compile_s"), "s", devices=devices,
                                method="JAX's compile events: tracing, lowering, XLA (cache reads included)",
                                compiling_calls=res["compiling_calls"])
                _free()
            ratios(report, num_envs, rates, args.figures, env_cfg)
    if len(args.devices) > 1 and "train" in args.figures:
        scaling(report, args, train_rates)
    if "time-to-target" in args.figures:
        time_to_target(report, args)
    return 0  # a figure that failed is reported in its line; the sweep itself completed
