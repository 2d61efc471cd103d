"""JAX's persistent compilation cache, switched on by the commands (never at import)."""

import pathlib

import jax


def enable(path: str) -> None:
    """Keeps compiled programs in ``path`` ('' leaves the cache off): a second run of the
    same configuration reads them instead of compiling (compile time dominates short runs)."""
    if path:
        jax.config.update("jax_compilation_cache_dir", str(pathlib.Path(path).expanduser()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
