"""A policy file's network in JAX: the jittable twin of ``inference.NumpyPolicy``, and the
JAX function of each activation a policy may use (the trainer's networks use them too).

Evaluation steps thousands of episodes through this function inside one compiled program,
so it must compute what the numpy reader computes: the matrix products run at full float32
precision. On a GPU, XLA's default would use TF32 for them (about 3e-4 relative error),
enough to turn a landing into a collision near the deck, and TF32 has broken MJX training
here before; ``tests/test_training.py`` holds the two within 1e-5 of each other.
"""

import jax
import jax.numpy as jnp

from mjx_landing.policy import inference

ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jax.nn.tanh, "swish": jax.nn.swish}
"""The JAX function of each of ``inference.ACTIVATIONS`` (inference.py has their numpy twins)."""


def jax_policy(policy: inference.NumpyPolicy):
    """The npz policy as a jittable function obs (..., 8) -> action (..., 3) in [-1, 1]."""
    mean, std = jnp.asarray(policy.obs_mean), jnp.asarray(policy.obs_std)
    weights = [jnp.asarray(w) for w in policy.weights]  # [(in, out)] per layer
    biases = [jnp.asarray(b) for b in policy.biases]  # [(out,)] per layer
    act = ACTIVATIONS[policy.metadata["activation"]]

    def apply(obs):
        x = (obs - mean) / std
        for i, (w, b) in enumerate(zip(weights, biases)):
            x = jnp.dot(x, w, precision=jax.lax.Precision.HIGHEST) + b
            if i < len(weights) - 1:
                x = act(x)
        return jnp.tanh(x[..., : policy.action_size])  # the Gaussian's mean, squashed

    return apply
