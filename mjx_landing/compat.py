"""Compatibility shim: Brax 0.14.2 on JAX >= 0.10.

Brax's ``ppo.train`` (and ``brax.training.pmap.bcast_local_devices``) call
``jax.device_put_replicated``, which JAX 0.10 removed (google/brax#671). ``install()``
puts back a function with the old contract -- every leaf stacked once per device, the
leading axis sharded over ``devices``. The stacking goes through an identity ``pmap`` so
the result carries exactly the sharding that ``pmap`` outputs carry: Brax feeds it to its
pmapped training epoch, and any other sharding (a ``NamedSharding`` on a mesh of our own)
makes JAX compile that epoch a second time. It is applied by ``training.train`` just before
Brax runs, never at import, and leaves a JAX that still has the function alone.

``cpu_lapack_warning`` names a JAX 0.10 hazard that no shim can fix: its CPU LAPACK
kernels split a batch over XLA's thread pool and wait for the pieces, so two batched
Cholesky factorisations (MJX's Newton solver) running at once can leave every pool thread
waiting (a deadlock, seen on 2 cores at 1 020 environments). JAX 0.11.1 and later build
without that path.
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


LAPACK_SAFE_BATCH = 160
"""Largest batch per CPU device not warned about or split: hangs seen at 320 episodes
(evaluation) and 1 020 environments (training); 160-episode evaluations and the test
suite's small batches ran without."""


def lapack_deadlock_risk(batch: int, backend: str, version: str = jax.__version__) -> bool:
    """Whether ``batch`` environments per device on ``backend`` may hit JAX 0.10's CPU
    LAPACK deadlock."""
    major_minor = tuple(int(x) for x in version.split(".")[:2])
    return backend == "cpu" and major_minor == (0, 10) and batch > LAPACK_SAFE_BATCH


def cpu_lapack_chunk(batch: int, backend: str, version: str = jax.__version__) -> int | None:
    """The batch to split ``batch`` episodes into to stay clear of the deadlock -- at most
    LAPACK_SAFE_BATCH, as even as the chunk count allows (336 episodes: 3 x 112, not 160 +
    160 + a last 16 padded to 160); None: no split needed."""
    if not lapack_deadlock_risk(batch, backend, version):
        return None
    return -(-batch // -(-batch // LAPACK_SAFE_BATCH))


def cpu_lapack_warning(batch: int, backend: str, version: str = jax.__version__) -> str | None:
    """A one-line warning when ``batch`` environments per device on ``backend`` may hit
    JAX 0.10's CPU LAPACK deadlock; None otherwise."""
    if not lapack_deadlock_risk(batch, backend, version):
        return None
    return (f"warning: {batch} environments per CPU device on jax {version}: its CPU LAPACK can "
            "deadlock at large batches (the run then stops with 0 % CPU); Python 3.12 with "
            f"jax 0.11.2 has no such problem, or use at most {LAPACK_SAFE_BATCH} envs per device")
