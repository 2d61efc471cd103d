"""The run folder -- config.json, metrics.jsonl, policy.npz, summary.json, report.png,
checkpoints/ -- and the lock that keeps a second training run out of a folder a live one holds."""

import contextlib
import errno
import fcntl
import json
import os
import pathlib

from mjx_landing import files

CONFIG = "config.json"
METRICS = "metrics.jsonl"
POLICY = "policy.npz"
SUMMARY = "summary.json"
REPORT = "report.png"  # mjx_landing/report.py: the run at a glance
CHECKPOINTS = "checkpoints"
LOCK = ".lock"
TRAIN_LOG = "train.log"  # written by the time-to-target benchmark: train.py's output


class RunFolderError(Exception):
    """The run folder cannot be used or written; the message is one line for the user."""


def prepare(out: str) -> pathlib.Path:
    """Creates the run folder and proves it writable, or raises RunFolderError."""
    run_dir = pathlib.Path(out).expanduser()
    problem = files.writable_folder(run_dir)
    if problem:
        raise RunFolderError(f"cannot write to output folder {run_dir}: {problem}")
    return run_dir


class Lock:
    """An exclusive ``flock`` on RUN_DIR/.lock for as long as a run lives. The kernel drops
    it when the process ends, however it ends, so a killed run leaves nothing stuck."""

    def __init__(self, run_dir: pathlib.Path):
        self.path = run_dir / LOCK
        self._fd = None

    def __enter__(self):
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):
                raise RunFolderError(f"{self.path.parent} is in use by a live training run (pid "
                                     f"{holder}); wait for it, stop it, or choose another --out") from None
            raise RunFolderError(f"cannot lock {self.path}: {e.strerror or e}") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc):
        if self._fd is not None:
            os.close(self._fd)  # releases the lock
            self._fd = None
        return False


@contextlib.contextmanager
def writing(run_dir: pathlib.Path, step: int | None = None):
    """Turns a failed write (a full disk, a folder made read-only) into RunFolderError."""
    try:
        yield
    except OSError as e:
        kept = "" if step is None else f"; the policy and checkpoint written before step {step:,} are intact"
        raise RunFolderError(f"cannot write to {run_dir}: {e.strerror or e}{kept}") from None


def read_metrics(path: pathlib.Path) -> list[dict]:
    """The rows of a metrics.jsonl; a line cut short (by a kill) or unreadable is skipped."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and "step" in row:
            rows.append(row)
    return rows


def append_metrics(path: pathlib.Path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def keep_metrics(path: pathlib.Path, count: int) -> list[dict]:
    """Rewrites metrics.jsonl with its first ``count`` rows (those a checkpoint knows of)."""
    rows = read_metrics(path)[:count]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    files.atomic_write(path, lambda f: f.write(text.encode()))
    return rows
