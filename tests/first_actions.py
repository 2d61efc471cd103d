"""The action distribution a policy's parameters give, as PPO's first unroll samples it."""

import numpy as np
from brax.training.acme import running_statistics, specs


def first_actions(nets, policy_params, obs):
    """The tanh-normal's loc and std (before tanh) the policy gives ``obs`` (N, O), with the
    observation normaliser as it starts (as at step 0)."""
    normaliser = running_statistics.init_state(specs.Array((obs.shape[-1],), np.float32))
    dist = nets.parametric_action_distribution.create_dist(nets.policy_network.apply(normaliser, policy_params, obs))
    return np.asarray(dist.loc), np.asarray(dist.scale)  # (N, A) each
