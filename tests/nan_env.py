"""A landing env whose physics breaks on schedule, for the robustness tests (not collected).

tests/test_robustness.py trains with it in-process and, through ``DRIVER``, in ``train.py``'s
code path in a subprocess: every training run there is one compiled program.
"""

import jax.numpy as jnp

from mjx_landing.task.env import LandingEnv


class NaNInjectingEnv(LandingEnv):
    """Breaks the physics (NaN joint velocities) at policy step 2 of every episode of a
    left-turning task (turn rate < 0): 3 of the 9 tasks, in training and in evaluation."""

    def step(self, state, action):
        inject = (state.info["policy_step"] == 2) & (state.info["task"][1] < 0)
        data = state.pipeline_state
        state = state.replace(pipeline_state=data.replace(qvel=jnp.where(inject, jnp.nan, data.qvel)))
        return super().step(state, action)


# ``python -c DRIVER ARGS...`` is train.py (``sys.exit(train.main(sys.argv[1:]))``) with
# NaNInjectingEnv in place of LandingEnv; run it with this folder on PYTHONPATH.
DRIVER = (
    "import sys\n"
    "from mjx_landing.cli import train\n"
    "from mjx_landing.task import env\n"
    "from nan_env import NaNInjectingEnv\n"
    "env.LandingEnv = NaNInjectingEnv\n"
    "sys.exit(train.main(sys.argv[1:]))\n"
)


def slow_checkpoints_driver(seconds: float) -> str:
    """``DRIVER`` with every checkpoint write announced on stdout ("writing checkpoint
    STEP") and slowed by ``seconds`` before it starts, as a slow disk would."""
    return (
        "import time\n"
        "from mjx_landing.training import checkpoints\n"
        "real_save = checkpoints.save\n"
        "def slow_save(run_dir, step, *rest):\n"
        "    print(f'writing checkpoint {step}', flush=True)\n"
        f"    time.sleep({seconds})\n"
        "    return real_save(run_dir, step, *rest)\n"
        "checkpoints.save = slow_save\n"
    ) + DRIVER
