"""Checkpoints of the whole training loop: written whole or not at all, read back exactly,
and on resume the newest readable one found.

A checkpoint is RUN_DIR/checkpoints/<step, 12 digits>.npz: every leaf of the loop's state
(``ppo.LoopState``: parameters, Adam state, normaliser, environment states, the evaluation
in flight, PRNG key; a leading device axis) as ``leaf0000``, ... and a JSON ``meta`` with
the host's bookkeeping (step, elapsed time, metrics rows written). Reading checks each
leaf against a template of the state the run would start with, so a checkpoint of another
configuration is refused rather than misread.
"""

import hashlib
import json
import pathlib
import zipfile
import zlib

import jax
import numpy as np

from mjx_landing import files
from mjx_landing.runfolder import CHECKPOINTS

FORMAT = "mjx_landing.checkpoint/1"
KEEP = 3
"""Checkpoints kept (the newest); older ones are deleted as new ones are written."""


class CheckpointError(Exception):
    """A checkpoint that cannot be read back; the message is one line."""


def _structure(tree) -> str:
    """A digest of the tree's leaf paths (names, not the treedef's text: that holds object
    addresses of static fields)."""
    paths = "\n".join(jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0])
    return hashlib.sha1(paths.encode()).hexdigest()[:16]


def listed(run_dir: pathlib.Path) -> list[tuple[int, pathlib.Path]]:
    """The run's checkpoints as (step, path), oldest first."""
    root = pathlib.Path(run_dir) / CHECKPOINTS
    if not root.is_dir():
        return []
    return sorted((int(p.stem), p) for p in root.glob("*.npz") if p.stem.isdigit())


def save(run_dir: pathlib.Path, step: int, state, meta: dict) -> pathlib.Path:
    """Writes ``state`` (host arrays) and ``meta`` atomically; keeps the newest KEEP."""
    root = pathlib.Path(run_dir) / CHECKPOINTS
    root.mkdir(exist_ok=True)
    leaves = jax.tree.leaves(state)
    arrays = {f"leaf{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    header = {"format": FORMAT, "step": int(step), "leaves": len(leaves), "structure": _structure(state), **meta}
    arrays["meta"] = np.array(json.dumps(header))
    path = root / f"{int(step):012d}.npz"
    files.atomic_write(path, lambda f: np.savez(f, **arrays))
    for _, old in listed(run_dir)[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def load(path: pathlib.Path, template) -> tuple[object, dict]:
    """(state, meta) from ``path``; ``template`` (arrays or ShapeDtypeStructs) gives the
    structure, shapes and dtypes the state must have."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            leaves = [z[f"leaf{i:04d}"] for i in range(int(meta["leaves"]))]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise CheckpointError(f"{path.name} is unreadable ({' '.join(str(e).split()) or type(e).__name__})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path.name} has format {meta.get('format')!r}, not {FORMAT}")
    expected = jax.tree.leaves(template)
    if meta.get("structure") != _structure(template) or len(leaves) != len(expected):
        raise CheckpointError(f"{path.name} holds the state of another configuration")
    for got, want in zip(leaves, expected):
        if got.shape != tuple(want.shape) or got.dtype != want.dtype:
            raise CheckpointError(f"{path.name} holds an array of {got.dtype}{list(got.shape)} where "
                                  f"this configuration has {want.dtype}{list(want.shape)}")
    return jax.tree.unflatten(jax.tree.structure(template), leaves), meta


def load_latest(run_dir: pathlib.Path, template, warn) -> tuple[object, dict, pathlib.Path]:
    """The newest checkpoint that reads back; ``warn(line)`` is told of each newer one
    skipped. Raises CheckpointError (one line) when none reads back."""
    found = listed(run_dir)
    if not found:
        raise CheckpointError(f"no checkpoint in {pathlib.Path(run_dir) / CHECKPOINTS}")
    skipped = []
    for _, path in reversed(found):
        try:
            state, meta = load(path, template)
        except CheckpointError as e:
            skipped.append(str(e))
            continue
        for reason in skipped:
            warn(f"warning: checkpoint {reason}; resuming from the one before, {path.name}")
        return state, meta, path
    raise CheckpointError(f"no usable checkpoint in {pathlib.Path(run_dir) / CHECKPOINTS}: "
                          + "; ".join(skipped))
