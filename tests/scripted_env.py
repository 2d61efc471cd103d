"""A landing env whose episodes end as their task says, for tests of the stop rule (not
collected).

The physics runs as usual, but the outcome is scripted by the episode's assigned speed:
at most 0.15 m/s, the episode lands at its first policy step; faster (the unseen task's
0.25 m/s too), it never ends before the time limit. So an evaluation's verdicts come at
known steps: a landing task passes within its rows' quota of policy steps, any other fails
at the time limit.
"""

import jax.numpy as jnp

from mjx_landing.task.env import LandingEnv

LANDS_AT_MOST = 0.15  # m/s: tasks this slow land at once


class ScriptedOutcomeEnv(LandingEnv):
    def step(self, state, action):
        state = super().step(state, action)
        landed = (state.info["policy_step"] == 1) & (state.info["assigned_task"][0] <= LANDS_AT_MOST)
        landed, never = landed.astype(jnp.float32), jnp.zeros(())
        metrics = {**state.metrics, "landed": landed, "collided": never, "out_of_bounds": never,
                   "nonfinite": never}
        return state.replace(done=landed, metrics=metrics)
