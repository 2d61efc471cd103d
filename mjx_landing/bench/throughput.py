"""The benchmark's measurements (``mjx-landing-bench`` runs them): ``mjx.step``
alone, the training environment, PPO training and the time to a target, each a function
that returns its figure's value and details."""

import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mujoco import mjx

from mjx_landing import constants as C
from mjx_landing import files, runtime
from mjx_landing.sim import plant as P
from mjx_landing.sim import scene
from mjx_landing.task import env as landing_env
from mjx_landing.task import wrappers
from mjx_landing.task.config import physics_steps_per_env_step
from mjx_landing.training import loop, run_folder
from mjx_landing.training.config import PRESETS, ConfigError, num_eval_envs  # noqa: F401 (sweep's too)


def log(text: str) -> None:
    print(f"[bench] {text}", file=sys.stderr, flush=True)


def batch_sharding(num_devices: int) -> NamedSharding:
    """Shards the leading (environment) axis over the first ``num_devices`` local devices."""
    mesh = Mesh(np.array(jax.local_devices()[:num_devices]), ("batch",))
    return NamedSharding(mesh, PartitionSpec("batch"))


def _signature(tree):
    return jax.tree.map(
        lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False), getattr(x, "sharding", None)), tree
    )


def time_calls(fn, carry, steps: int):
    """Compiles and warms ``fn`` (until its output types equal its input types), then
    times ``steps`` calls, each blocked on."""
    carry = runtime.strip_weak_types(carry)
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
def warp_data(mj_model, num_envs: int):
    """The initial state for a batch of ``num_envs`` on MJX's Warp back-end, with the
    capacity MJX's JAX back-end gives each environment: its contact slots and constraint rows.

    Warp keeps one contact buffer for the whole batch, so its size is set here, with the
    batch; ``vmap`` over the batch then repeats only the fields that are per environment."""
    jax_data = mjx.make_data(mj_model)
    contacts, rows = jax_data._impl.contact.dist.shape[0], jax_data._impl.efc_J.shape[0]
    return mjx.make_data(mj_model, impl="warp", naconmax=num_envs * contacts, njmax=rows)


def bench_raw(env_cfg, num_envs: int, steps: int, scan_length: int, sharding, impl: str = "jax") -> dict:
    """Physics steps/s of ``mjx.step`` alone, rotors at hover thrust, wheels at rest, on
    MJX's ``impl`` back-end ("jax", or "warp": one device, ``sharding`` unused)."""
    mj_model = scene.load_model(env_cfg.physics_dt)
    phys = P.make_physics(env_cfg.control_dt, env_cfg.physics_dt, mj_model=mj_model)
    drone = mj_model.body(C.DRONE_BODY).id
    hover = float(mj_model.body_subtreemass[drone]) * float(np.linalg.norm(mj_model.opt.gravity)) / 4
    if impl == "warp":
        import warp

        # Warp logs its start and each kernel load on stdout, the JSON lines' stream.
        warp.config.log_level = warp.LOG_WARNING
        model = mjx.put_model(mj_model, impl="warp")
        data0 = warp_data(mj_model, num_envs)
        batched = lambda data: jax.vmap(lambda _: data)(jnp.arange(num_envs))
        shardings = {}
    else:
        model = phys.model
        data0 = mjx.make_data(model)
        batched = lambda data: jax.device_put(
            jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), data), sharding)
        shardings = {"in_shardings": sharding, "out_shardings": sharding}
    ctrl = data0.ctrl.at[jnp.asarray(phys.ids.rotor_actuators)].set(hover)
    batch = batched(data0.replace(ctrl=ctrl))

    def one_env(d):
        def body(d, _):
            return mjx.step(model, d), None

        d, _ = jax.lax.scan(body, d, None, length=scan_length)
        return d

    fn = jax.jit(jax.vmap(one_env), donate_argnums=0, compiler_options=runtime.COMPILER_OPTIONS, **shardings)
    batch, warm, times = time_calls(fn, batch, steps)
    finite = bool(jax.device_get(jnp.all(jax.vmap(P.is_finite)(batch))))
    total = sum(times)
    return {
        "value": num_envs * scan_length * steps / total,
        "unit": "physics steps/s",
        "impl": impl,
        "physics_steps_per_call": scan_length,
        "physics_dt": env_cfg.physics_dt,
        "hover_thrust_per_rotor_N": round(hover, 6),
        "state_finite": finite,
        "drone_height_m": round(float(jnp.mean(jax.vmap(lambda d: P.drone_pose(phys, d)[0][2])(batch))), 6),
        **_timing_extra(warm, times),
    }


# --- Figure 2: the training environment ----------------------------------------------------
def env_rollout(env_cfg, num_envs: int, scan_length: int, sharding, seed: int):
    """The wrapped LandingEnv's jitted rollout of ``scan_length`` steps under uniform random
    actions: (fn, carry, reset_s, finished), ``fn(carry)`` the next carry, ``finished`` the
    list of each call's finished-episode count."""
    base_env = landing_env.LandingEnv(env_cfg)
    env = wrappers.wrap_for_training(base_env, episode_length=env_cfg.episode_length)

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
        compiler_options=runtime.COMPILER_OPTIONS,
    )
    finished = []

    def fn(carry):
        state, key, n_done = jitted(carry[:2])
        finished.append(n_done)
        return state, key

    carry = (state, jax.device_put(jax.random.PRNGKey(seed + 1), replicated))
    return fn, carry, reset_s, finished


def bench_env(env_cfg, num_envs: int, steps: int, scan_length: int, sharding, seed: int) -> dict:
    """Steps/s of the wrapped LandingEnv under jit with uniform random actions."""
    physics_per_env_step = physics_steps_per_env_step(env_cfg)
    fn, carry, reset_s, finished = env_rollout(env_cfg, num_envs, scan_length, sharding, seed)
    carry, warm, times = time_calls(fn, carry, steps)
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


# --- Figure 3: PPO training --------------------------------------------------------------------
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
    """PPO (``training.loop.train``) training env steps/s, compiling left out, and compile time."""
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
        result = loop.train(cfg, stream=sys.stderr)
        wall = time.perf_counter() - t
    if result.stopped_by is not None:  # Ctrl-C or SIGTERM stopped the run: the figure is void
        raise KeyboardInterrupt
    summary = result.summary
    p = cfg.ppo
    return {
        "value": summary["env_steps_per_s"],
        "unit": "env steps/s",
        "devices": summary["device"]["count"],
        "physics_steps_per_s": summary["env_steps_per_s"] * physics_steps_per_env_step(cfg.env),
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
        "stepped_envs": num_envs + num_eval_envs(cfg),
        "compile_cache": cfg.compile_cache or None,
    }


def bench_time_to_target(args) -> Iterator[dict]:
    """``mjx-landing-train`` once per seed (a subprocess each, as a user runs it, ``--train-args``
    added); yields each seed's summary.json figures as its run ends, so that a sweep cut
    short keeps the seeds it finished. ``--cold``: each run compiles into an empty cache of
    its own; otherwise they share ``--compile-cache`` (the first fills it)."""
    import shlex

    with tempfile.TemporaryDirectory(prefix="mjx_landing_ttt_") as tmp:
        for seed in args.seeds:
            out = os.path.join(tmp, f"seed{seed}")
            cache = os.path.join(tmp, f"cache{seed}") if args.cold else args.compile_cache
            cmd = [sys.executable, "-m", "mjx_landing.cli.train", "--seed", str(seed),
                   "--out", out, "--compile-cache", cache, *shlex.split(args.train_args)]
            log(f"time to target, seed {seed}: {' '.join(cmd[1:])}")
            t = time.perf_counter()
            lines = []
            with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) as proc:
                for line in proc.stdout:  # its progress, as it comes, on our stderr
                    sys.stderr.write(line)
                    lines.append(line)
            wall = time.perf_counter() - t
            if os.path.isdir(out):  # the log travels with the run folder (--keep)
                files.atomic_write(os.path.join(out, run_folder.TRAIN_LOG),
                                   lambda f: f.write("".join(lines).encode()))
            if proc.returncode != 0:
                yield {"seed": seed, "error": f"train.py exited {proc.returncode}"}
                continue
            with open(os.path.join(out, run_folder.SUMMARY)) as f:
                summary = json.load(f)
            if args.keep:  # the run folder, without its checkpoints
                keep = os.path.join(args.keep, f"seed{seed}")
                shutil.rmtree(keep, ignore_errors=True)
                shutil.copytree(out, keep, ignore=shutil.ignore_patterns(run_folder.CHECKPOINTS, run_folder.LOCK))
            yield {**summary, "process_wall_s": round(wall, 2), "cold_cache": bool(args.cold)}


