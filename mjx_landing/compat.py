"""JAX 0.10's CPU LAPACK deadlock: when a batch is at risk, and how to split it.

No shim can fix it: jax 0.10's CPU LAPACK kernels split a batch over XLA's thread pool
and wait for the pieces, so two batched Cholesky factorisations (MJX's Newton solver)
running at once can leave every pool thread waiting (a deadlock, seen on 2 cores at
1 020 environments). JAX 0.11.1 and later build without
that path.
"""

import jax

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
