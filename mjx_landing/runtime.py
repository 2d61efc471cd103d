"""The libraries' set-up, done by the commands and never at import: MJX imported without
its missing-Warp notice, the XLA options of the training programs, JAX's persistent
compilation cache, jax 0.10's CPU LAPACK hazard, matplotlib's file-only back-end, the
versions a run records, and strongly typed pytrees.

About the LAPACK hazard: no shim can fix it. jax 0.10's CPU LAPACK kernels split a batch
over XLA's thread pool and wait for the pieces, so two split Cholesky factorisations (MJX's
mass matrix and Newton solver) running at once can leave every pool thread waiting (a
deadlock at 0 % CPU, deaf to Ctrl-C). A batch that is never split cannot deadlock; JAX
0.11.1 and later build without the split.
"""

import contextlib
import io
import pathlib
import sys
from importlib import metadata

NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")
"""What ``import mujoco.mjx`` prints (on stdout) when ``warp-lang`` is not installed."""
LAPACK_SPLIT_WORK = 200_000
"""FLOP at and above which jax 0.10's CPU LAPACK splits a batch over its thread pool
(``kMinWorkPerTask`` in jaxlib/cpu/lapack_kernels.cc, GetLapackBatchChunkSize)."""


def largest_unsplit_batch(nv: int) -> int:
    """The largest batch of ``nv`` x ``nv`` Cholesky factorisations (nv^3 / 3 FLOP each, as
    jax 0.10 counts them) that jax 0.10 runs unsplit; its triangular solves of one
    right-hand side (nv^2 each) split only at a batch nv / 3 times larger."""
    return (LAPACK_SPLIT_WORK - 1) // (nv**3 // 3)


LAPACK_SAFE_BATCH = 146
"""Largest batch per CPU device that jax 0.10 never splits: ``largest_unsplit_batch`` of the
scene's 16 degrees of freedom (tests/test_console.py checks it against the loaded model).
Larger batches hung: 154-environment training at its first step, 3 times in 3 on 2 cores;
160-episode evaluations with the air near the deck, twice; 320 episodes; 1 020 environments."""
VERSIONED = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy")
"""The libraries whose versions a run, a policy file and a benchmark line record."""


def import_mjx() -> None:
    """Imports ``mujoco.mjx`` and passes on whatever it prints but the missing-Warp notices
    (with Warp installed it prints none of them, and nothing changes)."""
    if "mujoco.mjx" in sys.modules:
        return
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        import mujoco.mjx  # noqa: F401
    for line in printed.getvalue().splitlines(keepends=True):
        if not line.startswith(NOTICES):
            sys.stdout.write(line)


COMPILER_OPTIONS = {"xla_gpu_enable_while_loop_unrolling": "WHILE_LOOP_UNROLLING_DOUBLE_BUFFER"}
"""XLA options of the training programs, and of the benchmark's raw and env figures so that
they compare like with like. On a GPU every iteration of a while loop costs the launches of
its body and its loop condition; unrolled by two, loops of known trip count run half the
iterations. The 20-step GAE scan in each of Brax's PPO losses is the loop that gains: 5 120
iterations a training step at the default (256 gradient steps). The same operations run;
a CPU ignores the option. Measured in docs/performance.md, "While loops unrolled by two"."""


class CompiledOnce:
    """A ``pmap``ped function compiled ahead of its first call with ``COMPILER_OPTIONS``
    (``jax.pmap`` takes no compiler options) and kept: a later call whose inputs differ in
    shape or type raises JAX's TypeError instead of compiling again. With several
    processes it stays a plain ``pmap``, without the options: JAX's compiled ``pmap``
    wants the global arrays where ``pmap`` is given each process's own."""

    def __init__(self, fn):
        self.fn, self.executable = fn, None

    def compile(self, *args):
        """The executable for ``args``, compiled (or read from the compile cache) once."""
        import jax

        if self.executable is None:
            options = COMPILER_OPTIONS if jax.process_count() == 1 else None
            self.executable = self.fn.lower(*args).compile(compiler_options=options)
        return self.executable

    def __call__(self, *args):
        import jax

        if jax.process_count() > 1:
            return self.fn(*args)
        return self.compile(*args)(*args)


COMPILE_CACHE = "~/.cache/mjx_landing/jax"
"""Where train.py and eval.py keep JAX's persistent compilation cache by default."""


def enable_compile_cache(path: str) -> None:
    """Keeps compiled programs in ``path`` ('' leaves the cache off): a second run of the
    same configuration reads them instead of compiling (compile time dominates short runs)."""
    if path:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(path).expanduser()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _jax_version() -> str:
    import jax

    return jax.__version__


def lapack_deadlock_risk(batch: int, backend: str, version: str | None = None) -> bool:
    """Whether ``batch`` environments per device on ``backend`` may hit JAX 0.10's CPU
    LAPACK deadlock (``version``: JAX's, by default the installed one)."""
    major_minor = tuple(int(x) for x in (version or _jax_version()).split(".")[:2])
    return backend == "cpu" and major_minor == (0, 10) and batch > LAPACK_SAFE_BATCH


def cpu_lapack_chunk(batch: int, backend: str, version: str | None = None) -> int | None:
    """The batch to split ``batch`` episodes into to stay clear of the deadlock -- at most
    the safe batch, as even as the chunk count allows (336 episodes: 3 x 112, not 146 +
    146 + a last 44 padded to 146); None: no split needed."""
    if not lapack_deadlock_risk(batch, backend, version):
        return None
    return -(-batch // -(-batch // LAPACK_SAFE_BATCH))


def cpu_lapack_refusal(batch: int, backend: str, instead: str, version: str | None = None) -> str | None:
    """A one-line refusal when ``batch`` environments per device on ``backend`` would risk
    JAX 0.10's CPU LAPACK deadlock (a run that hangs at 0 % CPU, deaf to Ctrl-C); None
    otherwise. ``instead``: the command line that works here."""
    if not lapack_deadlock_risk(batch, backend, version):
        return None
    version = version or _jax_version()
    return (f"{batch} environments per CPU device on jax {version} would deadlock in its CPU LAPACK "
            f"(at most {LAPACK_SAFE_BATCH} run safely); run {instead}, or use Python 3.12 "
            "(jax 0.11.2 has no such problem) or a GPU")


def pyplot():
    """matplotlib's pyplot on the Agg back-end (files only, no display); imported when a
    plot is drawn, so that importing a module that plots costs nothing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def library_versions() -> dict[str, str]:
    """VERSIONED's installed versions ("absent" for one that is not)."""
    out = {}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def strip_weak_types(tree):
    """Strongly typed leaves: a weakly typed input would make the next call compile again."""
    import jax  # not at import: the policy's numpy reader may load this module without JAX
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)
