"""Compatibility shim: Brax 0.14.2 on JAX >= 0.10.

Brax's ``ppo.train`` (and ``brax.training.pmap.bcast_local_devices``) call
``jax.device_put_replicated``, which JAX 0.10 removed (google/brax#671). ``install()``
puts back a function with the old contract -- every leaf stacked once per device, the
leading axis sharded over ``devices``. The stacking goes through an identity ``pmap`` so
the result carries exactly the sharding that ``pmap`` outputs carry: Brax feeds it to its
pmapped training epoch, and any other sharding (a ``NamedSharding`` on a mesh of our own)
makes JAX compile that epoch a second time. It is applied by ``training.train`` just before
Brax runs, never at import, and leaves a JAX that still has the function alone.
"""

import jax
import numpy as np


def device_put_replicated(tree, devices):
    """One copy of every leaf of ``tree`` per device, stacked on a new leading axis."""
    devices = list(devices)
    stacked = jax.tree.map(
        lambda leaf: np.broadcast_to(np.asarray(leaf), (len(devices),) + np.shape(leaf)), tree
    )
    return jax.pmap(lambda x: x, devices=devices)(stacked)


def install() -> bool:
    """Adds ``jax.device_put_replicated`` if this JAX lacks it; True if it was added."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
