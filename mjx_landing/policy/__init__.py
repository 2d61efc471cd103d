"""The policy file: writing it (``export``), numpy-only inference (``inference``, which
also finds the shipped policies) and its network in JAX (``jax_policy``).

Imports the task (for the observation and action names) and the shared modules;
``inference`` imports nothing but numpy and the standard library."""
