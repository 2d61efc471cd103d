"""The paper's reward (eq. 3-5) as small named terms; their sum is the step reward.

phi(t) = -k * sum_i f(x_i) + R_dock over the six relative position/velocity components,
f(x) = |x| if |x| < 1 else x^2, and r_t = phi(t) + F(t) with the shaping
F(t) = gamma * phi(t) - phi(t-1). Terms: ``field`` (-k sum f at t), ``dock`` (R_dock on the
landing step) and ``shaping`` (F), so ``field + dock + shaping = r_t``.
"""

import jax.numpy as jnp


def field_cost(x):
    """Eq. 5 applied elementwise: |x| below 1, x^2 from 1 on."""
    ax = jnp.abs(x)
    return jnp.where(ax < 1.0, ax, x * x)


def potential(rel_pos_vel, landed, k, r_dock):
    """phi(t) of eq. 4 for the (6,) relative position/velocity vector."""
    return -k * jnp.sum(field_cost(rel_pos_vel)) + r_dock * landed


def reward_terms(rel_pos_vel, landed, phi_prev, k, r_dock, gamma):
    """The named terms of r_t and the new potential phi(t)."""
    phi = potential(rel_pos_vel, landed, k, r_dock)
    terms = {
        "field": -k * jnp.sum(field_cost(rel_pos_vel)),
        "dock": r_dock * landed,
        "shaping": gamma * phi - phi_prev,
    }
    return terms, phi
