"""Physics throughput of the control step: a jitted, vmapped ``lax.scan`` of control_step.

Prints one JSON line: the device, batch, timing, physics steps/s (= envs x control steps x
substeps / s) and control steps/s (= envs x control steps / s), and library versions.
Every env holds its own set-point near the drone's start and drives its own training task
(cycled over the nine), so the wheel contacts and the PID all do real work. Meant for CPU
(``JAX_PLATFORMS=cpu`` is the default here) but runs on any JAX backend.

    python scripts/cpu_physics_rate.py --batch 64 --steps 100 --repeats 5
"""

import argparse
import json
import os
import platform
import time
from importlib import metadata

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from mjx_landing import constants as C  # noqa: E402
from mjx_landing.sim import plant as P  # noqa: E402


def _version(name):
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="environments")
    parser.add_argument("--steps", type=int, default=100, help="control steps per timed call")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls after the warm-up")
    parser.add_argument("--physics-dt", type=float, default=0.01)
    parser.add_argument("--control-dt", type=float, default=0.02)
    args = parser.parse_args()

    physics = P.make_physics(control_dt=args.control_dt, physics_dt=args.physics_dt)
    data0 = mjx.make_data(physics.model)
    q = physics.ids.drone_qpos
    rng = np.random.default_rng(0)
    start = np.asarray(data0.qpos[q : q + 3])
    setpoints = jnp.asarray(start + rng.uniform(-0.2, 0.2, size=(args.batch, 3)), jnp.float32)
    tasks = np.asarray(C.TRAINING_TASKS, dtype=np.float32)
    commands = jnp.asarray(tasks[np.arange(args.batch) % len(tasks)])

    def rollout(data, ctrl, setpoint, command):
        def body(carry, _):
            data, ctrl = carry
            data, ctrl, _ = P.control_step(physics, data, ctrl, setpoint, command)
            return (data, ctrl), None

        (data, ctrl), _ = jax.lax.scan(body, (data, ctrl), None, length=args.steps)
        return data, ctrl

    run = jax.jit(jax.vmap(rollout))
    batch = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch,) + x.shape), tree)
    data, ctrl = batch(data0), batch(P.init_controller())

    t0 = time.perf_counter()
    data, ctrl = jax.block_until_ready(run(data, ctrl, setpoints, commands))
    compile_and_first_s = time.perf_counter() - t0

    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        data, ctrl = jax.block_until_ready(run(data, ctrl, setpoints, commands))
        times.append(time.perf_counter() - t0)
    best, median = min(times), float(np.median(times))
    control_steps = args.batch * args.steps
    physics_steps = control_steps * physics.n_substeps
    finite = bool(np.asarray(jax.vmap(P.is_finite)(data)).all())

    device = jax.devices()[0]
    print(json.dumps({
        "what": "jit(vmap(lax.scan(control_step))) throughput",
        "device": f"{device.platform}: {getattr(device, 'device_kind', '')}",
        "cpu_count": os.cpu_count(),
        "batch": args.batch,
        "control_steps_per_call": args.steps,
        "control_dt": args.control_dt,
        "physics_dt": args.physics_dt,
        "n_substeps": physics.n_substeps,
        "compile_and_first_call_s": round(compile_and_first_s, 2),
        "call_s_median": round(median, 4),
        "call_s_best": round(best, 4),
        "physics_steps_per_s": round(physics_steps / median),
        "control_steps_per_s": round(control_steps / median),
        "physics_steps_per_s_best": round(physics_steps / best),
        "final_state_finite": finite,
        "versions": {
            "python": platform.python_version(),
            "jax": _version("jax"),
            "jaxlib": _version("jaxlib"),
            "mujoco": _version("mujoco"),
            "mujoco-mjx": _version("mujoco-mjx"),
        },
    }))


if __name__ == "__main__":
    main()
