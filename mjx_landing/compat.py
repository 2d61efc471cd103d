"""Compatibility shim: Brax 0.14.2 on JAX >= 0.10.

Brax's ``ppo.train`` (and ``brax.training.pmap.bcast_local_devices``) call
``jax.device_put_replicated``, which JAX 0.10 removed (google/brax#671). ``install()``
puts back a function with the old contract -- every leaf stacked once per device, the
leading axis sharded over ``devices`` -- built on ``jax.device_put`` and a
``NamedSharding``, the migration JAX documents. It is applied by ``training.train`` just
before Brax runs, never at import, and leaves a JAX that still has the function alone.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_put_replicated(tree, devices):
    """One copy of every leaf of ``tree`` per device, stacked on a new leading axis."""
    devices = list(devices)
    sharding = NamedSharding(Mesh(np.array(devices), ("replica",)), PartitionSpec("replica"))

    def replicate(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf, (len(devices),) + leaf.shape), sharding)

    return jax.tree.map(replicate, tree)


def install() -> bool:
    """Adds ``jax.device_put_replicated`` if this JAX lacks it; True if it was added."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
