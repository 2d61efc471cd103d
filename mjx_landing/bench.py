"""Throughput benchmark: ``python -m mjx_landing.bench``.

Prints one JSON line per figure on stdout (progress and Brax's logging go to stderr):

- ``raw``: ``mjx.step`` of the scene alone (no controller, no env), rotors at hover
  thrust, ``jit(vmap)`` over a batch with a ``lax.scan`` of physics steps per call:
  physics steps/s.
- ``env``: the training environment (``LandingEnv`` under ``wrappers.wrap_for_training``:
  PID, drive, reward, termination, auto-reset) stepped with random actions in a
  ``lax.scan``: physics steps/s, with control and env steps/s alongside.
- ``env_over_raw``: env physics steps/s / raw physics steps/s at the same batch.
- ``train``: PPO training (``training.train``) env steps/s, compiling left out, and
  ``train_compile``: the seconds spent building its programs.
- ``train_over_env``: training env steps/s / env-alone env steps/s at the same batch.
- ``time_to_target`` (``--figures time-to-target``): ``train.py`` once per ``--seeds``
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

import argparse
import dataclasses
import datetime
import gc
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_landing import quiet

quiet.import_mjx()  # stdout is for JSON lines
from mujoco import mjx  # noqa: E402

from mjx_landing import config as config_lib  # noqa: E402
from mjx_landing import constants as C  # noqa: E402
from mjx_landing import env as landing_env  # noqa: E402
from mjx_landing import export, models, signals, training, wrappers  # noqa: E402
from mjx_landing import physics as P  # noqa: E402

FIGURES = ("raw", "env", "train", "time-to-target")
UNITS = {"raw": "physics steps/s", "env": "physics steps/s", "train": "env steps/s",
         "time-to-target": "s"}
DEFAULT_NUM_ENVS = (2048, 8192, 32768)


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

    def __init__(self, out: str | None, devices_used: int):
        self.out = out
        first = jax.devices()[0]
        self.common = {
            "device": {"kind": first.device_kind, "platform": first.platform},
            "versions": export.library_versions(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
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
            "xla_flags": self.common["xla_flags"],
            "commit": self.common["commit"],
            "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }
        line = json.dumps(row)
        print(line, flush=True)
        if self.out:
            with open(self.out, "a") as f:
                f.write(line + "\n")
        return row


def log(text: str) -> None:
    print(f"[bench] {text}", file=sys.stderr, flush=True)


def batch_sharding(num_devices: int) -> NamedSharding:
    """Shards the leading (environment) axis over the first ``num_devices`` local devices."""
    mesh = Mesh(np.array(jax.local_devices()[:num_devices]), ("batch",))
    return NamedSharding(mesh, PartitionSpec("batch"))


def _strip_weak_type(tree):
    """As Brax does: a weakly typed leaf would make the second call compile again."""
    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


def _signature(tree):
    return jax.tree.map(
        lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False), getattr(x, "sharding", None)), tree
    )


def _time_calls(fn, carry, steps: int):
    """Compiles and warms ``fn`` (until its output types equal its input types), then
    times ``steps`` calls, each blocked on."""
    carry = _strip_weak_type(carry)
    t = time.perf_counter()
    for warmup in range(1, 4):
        before = _signature(carry)
        carry = jax.block_until_ready(fn(carry))
        if _signature(carry) == before:
            break
    first_call = time.perf_counter() - t
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        carry = jax.block_until_ready(fn(carry))
        times.append(time.perf_counter() - t)
    return carry, (first_call, warmup), times


def _timing_extra(warm: tuple[float, int], times: list[float]) -> dict:
    first_call, warmup = warm
    return {
        "timed_calls": len(times),
        "warmup_calls": warmup,
        "warmup_s": round(first_call, 4),  # compile + the warm-up call(s)
        "call_s_median": round(statistics.median(times), 6),
        "call_s_min": round(min(times), 6),
        "call_s_max": round(max(times), 6),
    }


# --- Figure 1: raw mjx.step ----------------------------------------------------------------
def bench_raw(env_cfg, num_envs: int, steps: int, scan_length: int, sharding) -> dict:
    """Physics steps/s of ``mjx.step`` alone, rotors at hover thrust, wheels at rest."""
    mj_model = models.load_model(env_cfg.physics_dt)
    phys = P.make_physics(env_cfg.control_dt, env_cfg.physics_dt, mj_model=mj_model)
    model = phys.model
    drone = mj_model.body(C.DRONE_BODY).id
    hover = float(mj_model.body_subtreemass[drone]) * float(np.linalg.norm(mj_model.opt.gravity)) / 4
    data0 = mjx.make_data(model)
    ctrl = data0.ctrl.at[jnp.asarray(phys.ids.rotor_actuators)].set(hover)
    data0 = data0.replace(ctrl=ctrl)
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), data0)
    batch = jax.device_put(batch, sharding)

    def one_env(d):
        def body(d, _):
            return mjx.step(model, d), None

        d, _ = jax.lax.scan(body, d, None, length=scan_length)
        return d

    fn = jax.jit(jax.vmap(one_env), in_shardings=sharding, out_shardings=sharding, donate_argnums=0)
    batch, warm, times = _time_calls(fn, batch, steps)
    finite = bool(jax.device_get(jnp.all(jax.vmap(P.is_finite)(batch))))
    total = sum(times)
    return {
        "value": num_envs * scan_length * steps / total,
        "unit": "physics steps/s",
        "physics_steps_per_call": scan_length,
        "physics_dt": env_cfg.physics_dt,
        "hover_thrust_per_rotor_N": round(hover, 6),
        "state_finite": finite,
        **_timing_extra(warm, times),
    }


# --- Figure 2: the training environment ----------------------------------------------------
def bench_env(env_cfg, num_envs: int, steps: int, scan_length: int, sharding, seed: int) -> dict:
    """Steps/s of the wrapped LandingEnv under jit with uniform random actions."""
    base_env = landing_env.LandingEnv(env_cfg)
    env = wrappers.wrap_for_training(base_env, episode_length=env_cfg.episode_length)
    physics_per_env_step = env_cfg.control_steps * base_env.physics.n_substeps

    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(seed), num_envs), sharding)
    t = time.perf_counter()
    state = jax.block_until_ready(jax.jit(env.reset, out_shardings=sharding)(keys))
    reset_s = time.perf_counter() - t

    def rollout(carry):
        state, key = carry

        def body(c, _):
            s, k = c
            k, ka = jax.random.split(k)
            action = jax.random.uniform(ka, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = env.step(s, action)
            return (s, k), jnp.sum(s.done)

        (state, key), dones = jax.lax.scan(body, (state, key), None, length=scan_length)
        return state, key, jnp.sum(dones)

    replicated = NamedSharding(sharding.mesh, PartitionSpec())
    jitted = jax.jit(
        rollout, in_shardings=((sharding, replicated),),
        out_shardings=(sharding, replicated, replicated), donate_argnums=0,
    )
    finished = []

    def fn(carry):
        state, key, n_done = jitted(carry[:2])
        finished.append(n_done)
        return state, key

    carry = (state, jax.device_put(jax.random.PRNGKey(seed + 1), replicated))
    carry, warm, times = _time_calls(fn, carry, steps)
    total = sum(times)
    env_sps = num_envs * scan_length * steps / total
    episodes = int(sum(int(x) for x in finished[1:]))
    return {
        "value": env_sps * physics_per_env_step,
        "unit": "physics steps/s",
        "control_steps_per_s": env_sps * env_cfg.control_steps,
        "env_steps_per_s": env_sps,
        "env_steps_per_call": scan_length,
        "physics_steps_per_env_step": physics_per_env_step,
        "control_steps_per_env_step": env_cfg.control_steps,
        "episodes_finished_in_timed_calls": episodes,
        "reset_compile_and_run_s": round(reset_s, 4),
        **_timing_extra(warm, times),
    }


# --- Figure 3: Brax PPO ----------------------------------------------------------------------
def ppo_batch(num_envs: int, preset_minibatches: int, unrolls_per_update: int) -> tuple[int, int]:
    """(batch_size, num_minibatches) with batch_size * num_minibatches = num_envs * k.

    Every update then consumes exactly ``k`` unrolls of every environment (k = 1: one
    unroll, as MuJoCo Playground's 8192 envs x 256 x 32). The preset's minibatch count is
    kept when it divides num_envs * k, else the largest common divisor of the two is used.
    """
    trajectories = num_envs * unrolls_per_update
    minibatches = int(np.gcd(preset_minibatches, trajectories))
    return trajectories // minibatches, minibatches


def bench_train(base_cfg, num_envs: int, args, devices: int) -> dict:
    """PPO (``training.train``) training env steps/s, compiling left out, and compile time."""
    ppo_preset = base_cfg.ppo
    batch_size, minibatches = ppo_batch(num_envs, ppo_preset.num_minibatches, args.unrolls_per_update)
    with tempfile.TemporaryDirectory(prefix="mjx_landing_bench_") as run_dir:
        cfg = dataclasses.replace(
            base_cfg,
            ppo=dataclasses.replace(ppo_preset, num_envs=num_envs, num_timesteps=args.train_timesteps,
                                    batch_size=batch_size, num_minibatches=minibatches),
            eval_episodes=args.eval_episodes or base_cfg.eval_episodes,
            target_success=None, out=run_dir, devices=devices, compile_cache=args.compile_cache,
            seed=args.seed, checkpoint_every=0.0,
        )
        t = time.perf_counter()
        result = training.train(cfg, stream=sys.stderr)
        wall = time.perf_counter() - t
    if result.stopped_by is not None:  # Ctrl-C or SIGTERM stopped the run: the figure is void
        raise KeyboardInterrupt
    summary = result.summary
    p = cfg.ppo
    return {
        "value": summary["env_steps_per_s"],
        "unit": "env steps/s",
        "devices": summary["device"]["count"],
        "physics_steps_per_s": summary["env_steps_per_s"] * cfg.env.control_steps
        * config_lib.substeps(cfg.env.control_dt, cfg.env.physics_dt),
        "compile_s": summary["compile_s"],
        "train_s": summary["train_s"],
        "compiling_calls": summary["compiling_calls"],
        "env_steps_trained": result.steps,
        "train_wall_s": round(wall, 3),
        "batch_size": p.batch_size,
        "num_minibatches": p.num_minibatches,
        "unroll_length": p.unroll_length,
        "num_updates_per_batch": p.num_updates_per_batch,
        "unrolls_per_update": args.unrolls_per_update,
        "hidden_sizes": list(p.hidden_sizes),
        "eval_episodes": cfg.eval_episodes,
        "stepped_envs": num_envs + cfg.eval_episodes * (len(cfg.env.tasks) + 1),
        "compile_cache": cfg.compile_cache or None,
    }


def bench_time_to_target(args) -> list[dict]:
    """``train.py`` once per seed (a subprocess each, as a user runs it, ``--train-args``
    added); each seed's summary.json figures. ``--cold``: each run compiles into an empty
    cache of its own; otherwise they share ``--compile-cache`` (the first fills it)."""
    import shlex

    rows = []
    with tempfile.TemporaryDirectory(prefix="mjx_landing_ttt_") as tmp:
        for seed in args.seeds:
            out = os.path.join(tmp, f"seed{seed}")
            cache = os.path.join(tmp, f"cache{seed}") if args.cold else args.compile_cache
            cmd = [sys.executable, str(C.ROOT / "train.py"), "--seed", str(seed),
                   "--out", out, "--compile-cache", cache, *shlex.split(args.train_args)]
            log(f"time to target, seed {seed}: {' '.join(cmd[1:])}")
            t = time.perf_counter()
            proc = subprocess.run(cmd, stdout=sys.stderr, stderr=sys.stderr)
            wall = time.perf_counter() - t
            if proc.returncode != 0:
                rows.append({"seed": seed, "error": f"train.py exited {proc.returncode}"})
                continue
            with open(os.path.join(out, "summary.json")) as f:
                summary = json.load(f)
            rows.append({**summary, "process_wall_s": round(wall, 2), "cold_cache": bool(args.cold)})
            if args.keep:  # the run folder, without its checkpoints
                keep = os.path.join(args.keep, f"seed{seed}")
                shutil.rmtree(keep, ignore_errors=True)
                shutil.copytree(out, keep, ignore=shutil.ignore_patterns("checkpoints", ".lock"))
    return rows


# --- Driver -------------------------------------------------------------------------------------
def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m mjx_landing.bench",
        description="Throughput of the raw MJX scene, the landing env and Brax PPO training "
        "(one JSON line per figure on stdout).",
    )
    parser.add_argument("--num-envs", type=int, nargs="+", default=list(DEFAULT_NUM_ENVS),
                        help="batch sizes (total over devices); default: %(default)s")
    parser.add_argument("--figures", nargs="+", choices=FIGURES, default=["raw", "env", "train"],
                        help="figures to measure; default: raw env train")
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
                        help="time-to-target: copy each run folder (no checkpoints) into KEEP/seed<N>")
    parser.add_argument("--preset", default="default", choices=sorted(config_lib.PRESETS),
                        help="config preset the env and PPO settings come from; default: %(default)s")
    parser.add_argument("--devices", type=int, nargs="+", default=None,
                        help="local device count(s) to measure, each in turn (default: all local "
                        "devices); raw/env shard the batch over them, train passes it to "
                        "training.train; several counts add train_scaling lines")
    parser.add_argument("--matmul-precision", default="highest",
                        choices=("default", "high", "highest"),
                        help="jax.default_matmul_precision for raw/env (training uses highest); "
                        "default: %(default)s")
    parser.add_argument("--compile-cache", default="",
                        help="JAX persistent compile cache for the train figure ('' = off, so that "
                        "compile_s is a real compile); default: off")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also append the JSON lines to this file")
    args = parser.parse_args(argv)
    for name in ("steps", "scan_length", "train_timesteps", "unrolls_per_update"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if any(n < 1 for n in args.num_envs):
        parser.error("--num-envs must be positive")
    if args.devices is None:
        args.devices = [jax.local_device_count()]
    if not all(1 <= n <= jax.local_device_count() for n in args.devices):
        parser.error(f"--devices must be between 1 and {jax.local_device_count()} "
                     f"(the {jax.default_backend()} devices visible), got {' '.join(map(str, args.devices))}")
    if len(set(args.devices)) != len(args.devices):
        parser.error("--devices lists a count twice")
    return args


def _free() -> None:
    gc.collect()
    jax.clear_caches()


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        return sweep(args)
    except (KeyboardInterrupt, signals.StopNow):  # Ctrl-C, also inside the train figure
        log("interrupted: the figures printed before this line stand; the one in progress is dropped")
        return 130


def sweep(args) -> int:
    """Measures every figure of ``args`` at every batch and device count, printing each line."""
    base_cfg = config_lib.PRESETS[args.preset]
    env_cfg = config_lib.shaping_discount_of(base_cfg.env, base_cfg.ppo.discounting)
    report = Reporter(args.out, args.devices[0])
    log(f"{' / '.join(map(str, args.devices))} x {jax.devices()[0].device_kind} "
        f"({jax.default_backend()}), figures {args.figures}, num_envs {args.num_envs}")
    failures = 0
    train_rates = {}  # (num_envs, devices) -> train env steps/s

    for n_dev in args.devices:
        sharding = batch_sharding(n_dev)
        report.devices_used = n_dev
        for num_envs in args.num_envs:
            rates = {}
            for figure in (f for f in args.figures if f != "time-to-target"):
                extra_common = {}
                if figure in ("raw", "env") and num_envs % n_dev:
                    report.emit(figure, num_envs, None, UNITS[figure],
                                error=f"num_envs not divisible by {n_dev} devices")
                    failures += 1
                    continue
                log(f"{figure} @ {num_envs} envs on {n_dev} device(s) ...")
                try:
                    if figure == "raw":
                        with jax.default_matmul_precision(args.matmul_precision):
                            res = bench_raw(env_cfg, num_envs, args.steps,
                                            args.scan_length * env_cfg.control_steps
                                            * round(env_cfg.control_dt / env_cfg.physics_dt), sharding)
                        extra_common["matmul_precision"] = args.matmul_precision
                    elif figure == "env":
                        with jax.default_matmul_precision(args.matmul_precision):
                            res = bench_env(env_cfg, num_envs, args.steps, args.scan_length, sharding,
                                            args.seed)
                        extra_common["matmul_precision"] = args.matmul_precision
                    else:
                        res = bench_train(base_cfg, num_envs, args, n_dev)
                        extra_common["matmul_precision"] = "highest"
                except config_lib.ConfigError as e:
                    report.emit(figure, num_envs, None, UNITS[figure], error=str(e))
                    failures += 1
                    _free()
                    continue
                except Exception as e:  # noqa: BLE001 -- only out-of-memory is absorbed
                    if not is_out_of_memory(e):
                        raise
                    log(f"{figure} @ {num_envs}: out of memory: {str(e).splitlines()[0][:300]}")
                    report.emit(figure, num_envs, None, UNITS[figure], error="out of memory",
                                detail=str(e).splitlines()[0][:300])
                    failures += 1
                    _free()
                    continue
                value, unit = res.pop("value"), res.pop("unit")
                devices = res.pop("devices", None)
                compile_s = res.get("compile_s")
                report.emit(figure, num_envs, value, unit, devices=devices, **extra_common, **res)
                rates[figure] = value
                if figure == "train":
                    train_rates[(num_envs, n_dev)] = value
                    report.emit("train_compile", num_envs, compile_s, "s", devices=devices,
                                method="JAX's compile events: tracing, lowering, XLA (cache reads included)",
                                compiling_calls=res["compiling_calls"])
                _free()
            if "env" in rates and "train" in rates:
                env_sps = rates["env"] / (env_cfg.control_steps * config_lib.substeps(env_cfg.control_dt, env_cfg.physics_dt))
                report.emit("train_over_env", num_envs, rates["train"] / env_sps,
                            "ratio of env steps/s (training / env alone)", train_env_steps_per_s=rates["train"],
                            env_env_steps_per_s=env_sps,
                            note="training also steps the evaluation's episodes beside the batch")
            if "raw" in args.figures and "env" in args.figures:
                if "raw" in rates and "env" in rates:
                    report.emit("env_over_raw", num_envs, rates["env"] / rates["raw"],
                                "ratio of physics steps/s (env / raw)",
                                env_physics_steps_per_s=rates["env"], raw_physics_steps_per_s=rates["raw"])
                else:
                    report.emit("env_over_raw", num_envs, None, "ratio of physics steps/s (env / raw)",
                                error="raw or env figure missing")
    if len(args.devices) > 1 and "train" in args.figures:
        base = args.devices[0]
        for num_envs in args.num_envs:
            for n_dev in args.devices[1:]:
                rate, ref = train_rates.get((num_envs, n_dev)), train_rates.get((num_envs, base))
                extra = {"train_env_steps_per_s": rate, "reference_devices": base,
                         "reference_train_env_steps_per_s": ref}
                if rate is None or ref is None:
                    report.emit("train_scaling", num_envs, None, f"x the {base}-device train rate",
                                devices=n_dev, error="a train figure is missing", **extra)
                    continue
                report.emit("train_scaling", num_envs, rate / ref, f"x the {base}-device train rate",
                            devices=n_dev, ideal=n_dev / base,
                            efficiency=(rate / ref) / (n_dev / base), **extra)
    if "time-to-target" in args.figures:
        rows = bench_time_to_target(args)
        for row in rows:
            report.emit("time_to_target", row.get("num_envs"), row.get("time_to_target_s"), "s",
                        **{k: v for k, v in row.items() if k not in ("num_envs", "device", "versions")})
        reached = [r["time_to_target_s"] for r in rows if r.get("target_reached")]
        report.emit("time_to_target_median", rows[0].get("num_envs") if rows else None,
                    statistics.median(reached) if len(reached) == len(rows) and rows else None, "s",
                    seeds=args.seeds, reached=len(reached), cold_cache=bool(args.cold),
                    per_seed=[r.get("time_to_target_s") for r in rows], train_args=args.train_args)
    if failures:
        log(f"{failures} figure(s) failed; see their 'error' lines")
    return 0  # a figure that failed is reported in its line; the sweep itself completed


if __name__ == "__main__":
    sys.exit(main())
