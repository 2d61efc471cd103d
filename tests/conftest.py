"""Shared test setup: JAX on CPU, a persistent compilation cache, session-wide physics.

The compilation cache lives at a fixed folder (``tests/compile_cache.py``) so that a
second run of the suite, and a CI job that keeps that folder, skips most of XLA's compile
time; the training subprocesses of the tests share it. It is switched on here, never when
the library is imported. The suite runs on CPU unless ``JAX_PLATFORMS`` says otherwise.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402  (after JAX_PLATFORMS)
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from compile_cache import CACHE_DIR  # noqa: E402  (tests/ is on sys.path)
from mujoco import mjx  # noqa: E402

from mjx_landing.sim import plant as P  # noqa: E402

CACHE_DIR.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def make_rollout(physics: P.Physics, data0: mjx.Data):
    """One environment's closed-loop rollout as a pure function (jit or vmap it).

    ``rollout(qpos0 (nq,), setpoint (3,), commands (T, 2), motors_on ())`` starts from
    ``data0`` with ``qpos0``, holds the drone set-point, feeds the UGV command of each
    control step and returns per-control-step arrays (leading axis T, the state *after*
    that step): drone ``pos``/``quat``/``vel``, ``ugv`` = physics.ugv_motion (forward
    speed, yaw rate), ``target`` = landing-target position, ``touched`` (4,) in
    physics.TOUCH_CATEGORIES order, ``finite``.
    """

    def rollout(qpos0, setpoint, commands, motors_on):
        data = data0.replace(qpos=qpos0)

        def body(carry, command):
            data, ctrl = carry
            data, ctrl, touched = P.control_step(
                physics, data, ctrl, setpoint, command, motors_on
            )
            pos, quat, vel, _ = P.drone_pose(physics, data)
            target, _ = P.landing_target(physics, data)
            out = dict(
                pos=pos,
                quat=quat,
                vel=vel,
                ugv=P.ugv_motion(physics, data),
                target=target,
                touched=touched,
                finite=P.is_finite(data),
            )
            return (data, ctrl), out

        _, out = jax.lax.scan(body, (data, P.init_controller()), commands)
        return out

    return rollout


@pytest.fixture(scope="session")
def physics() -> P.Physics:
    """The default physics bundle (control and physics steps 0.02 s)."""
    return P.make_physics()


@pytest.fixture(scope="session")
def data0(physics) -> mjx.Data:
    """The scene's initial mjx.Data (UGV at the origin, drone at the nominal start)."""
    return mjx.make_data(physics.model)


@pytest.fixture(scope="session")
def rollout_one(physics, data0):
    """Jitted single-environment rollout (see make_rollout); compiles once per horizon T."""
    return jax.jit(make_rollout(physics, data0))


@pytest.fixture(scope="session")
def rollout_batch(physics, data0):
    """Jitted, vmapped rollout over a leading batch axis of every argument."""
    return jax.jit(jax.vmap(make_rollout(physics, data0)))


def as_f32(x):
    return jnp.asarray(x, dtype=jnp.float32)


@pytest.fixture(scope="session")
def killed_run(tmp_path_factory):
    """The suite's smoke training run, SIGKILLed after its first checkpoint (smoke_runs.py)."""
    import smoke_runs

    return smoke_runs.start_killed_run(tmp_path_factory.mktemp("research") / "run")


@pytest.fixture(scope="session")
def resumed_run(killed_run):
    """That run finished with --resume."""
    import smoke_runs

    return smoke_runs.resume_run(killed_run)
