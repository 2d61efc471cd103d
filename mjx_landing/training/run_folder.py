"""The run folder -- config.json, metrics.jsonl, policy.npz, summary.json, report.png,
checkpoints/ -- and the lock that keeps a second training run out of a folder a live one holds."""

import contextlib
import errno
import fcntl
import json
import os
import pathlib
import shutil
import sys
import time

from mjx_landing import files

CONFIG = "config.json"
METRICS = "metrics.jsonl"
POLICY = "policy.npz"
SUMMARY = "summary.json"
REPORT = "report.png"  # mjx_landing/report.py: the run at a glance
CHECKPOINTS = "checkpoints"
LOCK = ".lock"
TRAIN_LOG = "train.log"  # the run's console output (stdout and stderr), appended by each process
RUNS = "runs"  # where runs go without --out
LATEST = "latest"  # RUNS/latest: a symlink to the newest run started without --out
RUN_FILES = (CONFIG, METRICS, CHECKPOINTS, LOCK)
"""Any of these marks a folder as a run folder (the only kind --overwrite empties)."""


class RunFolderError(Exception):
    """The run folder cannot be used or written; the message is one line for the user."""


def fresh_name(preset: str, seed: int, root: str = RUNS) -> str:
    """A run folder that does not exist yet: ROOT/{preset}-s{seed}-{YYYYmmdd-HHMMSS}, with
    -2, -3, ... added where a run of the same second has it."""
    stem = pathlib.Path(root) / f"{preset}-s{seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    path, n = stem, 1
    while path.exists() or path.is_symlink():
        n += 1
        path = stem.with_name(f"{stem.name}-{n}")
    return str(path)


def point_latest(run_dir: pathlib.Path) -> None:
    """Makes RUN_DIR's sibling ``latest`` a symlink to it, replacing the old link by rename
    (never a moment without one); a real folder named ``latest`` is left alone."""
    link = run_dir.parent / LATEST
    if link.exists() and not link.is_symlink():
        return
    tmp = run_dir.parent / f".{LATEST}.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    os.symlink(run_dir.name, tmp)
    os.replace(tmp, link)


def is_run_folder(run_dir: pathlib.Path) -> bool:
    return any((run_dir / name).exists() for name in RUN_FILES)


def check_out(out: str | None, resume: bool, overwrite: bool) -> pathlib.Path:
    """The run folder ``out`` names, or RunFolderError (one line) where a run may not go
    there: '' or the current folder; an existing non-empty folder, unless ``resume`` (it
    continues there) or ``overwrite`` of a run folder (emptied once the run owns it).
    Writes nothing."""
    if out is None or not str(out).strip():
        raise RunFolderError("--out '' names no folder: give a new folder (or leave --out out for "
                             f"a new one under {RUNS}/)")
    run_dir = pathlib.Path(out).expanduser()
    if run_dir.resolve() == pathlib.Path.cwd().resolve():
        raise RunFolderError(f"--out {out} is the current folder: give a folder of its own for the run")
    holder = live_holder(run_dir)
    if holder is not None:
        raise _in_use(run_dir / LOCK, holder)
    if resume or not run_dir.is_dir() or not any(run_dir.iterdir()):
        return run_dir
    if not overwrite:
        raise RunFolderError(f"{run_dir} already holds files: choose a new --out, continue its run with "
                             f"--resume {run_dir}, or give --overwrite to empty it first")
    if not is_run_folder(run_dir):
        raise RunFolderError(f"{run_dir} holds files but no run (no {CONFIG}, {METRICS} or "
                             f"{CHECKPOINTS}/): --overwrite empties only run folders")
    return run_dir


def empty(run_dir: pathlib.Path) -> None:
    """Removes everything in RUN_DIR but its lock (held by this run): an earlier run's
    files, TensorBoard events and temporary files included."""
    for entry in run_dir.iterdir():
        if entry.name == LOCK:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def abandon(run_dir: pathlib.Path) -> None:
    """A fresh run stopped before its first checkpoint: its folder emptied (lock and all),
    so that it is clean rather than a run that cannot resume."""
    if any((run_dir / CHECKPOINTS).glob("*.npz")):
        return
    empty(run_dir)
    (run_dir / LOCK).unlink(missing_ok=True)


def abort_cleanup(run_dir: pathlib.Path, lock: "Lock", resume: bool):
    """What a stop at once (a second signal, or one before the training steps run) does to
    the run folder: before the run claims it, the lock file goes back to how it was; after,
    a fresh run's folder is emptied unless it holds a checkpoint (``abandon``). Either way
    the folder is resumable or clean, never a half-started run."""
    def cleanup() -> None:
        if not lock.claimed:
            lock.undo()
        elif not resume:
            abandon(run_dir)
    return cleanup


def sweep_temporary(run_dir: pathlib.Path) -> list[pathlib.Path]:
    """Deletes the temporary files (``files.atomic_write``'s) a killed writer left in the
    run folder and its checkpoints; call it only while holding the folder's lock."""
    found = [*run_dir.glob(".*.tmp"), *(run_dir / CHECKPOINTS).glob(".*.tmp")]
    for path in found:
        path.unlink(missing_ok=True)
    return found


def prepare(out: str) -> pathlib.Path:
    """Creates the run folder and proves it writable, or raises RunFolderError."""
    run_dir = pathlib.Path(out).expanduser()
    problem = files.writable_folder(run_dir)
    if problem:
        raise RunFolderError(f"cannot write to output folder {run_dir}: {problem}")
    return run_dir


def _in_use(path: pathlib.Path, holder: str) -> RunFolderError:
    return RunFolderError(f"{path.parent} is in use by a live training run (pid {holder or '?'}); wait "
                          "for it, stop it, or choose another --out")


def live_holder(run_dir: pathlib.Path) -> str | None:
    """The pid a live run wrote into RUN_DIR/.lock while it holds it, else None (no lock,
    or a dead run's). Writes nothing."""
    try:
        fd = os.open(run_dir / LOCK, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return os.read(fd, 32).decode(errors="replace").strip() or "?"
    finally:
        os.close(fd)  # releases a lock taken here
    return None


class Lock:
    """An exclusive ``flock`` on RUN_DIR/.lock for as long as a run lives. The kernel drops
    it when the process ends, however it ends, so a killed run leaves nothing stuck.
    The lock file holds the holder's pid; a run that is refused before it ``claim``s the
    folder puts the file's earlier bytes back, so a refused run changes nothing."""

    def __init__(self, run_dir: pathlib.Path):
        self.path = run_dir / LOCK
        self._fd = None
        self._before = None  # the lock file's bytes before this run (None: claimed, or new)
        self._created = False  # this run made the lock file

    def __enter__(self):
        self._created = not self.path.exists()
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):
                raise _in_use(self.path, holder) from None
            raise RunFolderError(f"cannot lock {self.path}: {e.strerror or e}") from None
        self._before = os.pread(fd, 1 << 16, 0)
        self._fd = fd
        self._write(str(os.getpid()).encode())
        return self

    def _write(self, data: bytes) -> None:
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, data, 0)

    def claim(self) -> None:
        """The run has been accepted: the lock file keeps this process's id."""
        self._before = None

    @property
    def claimed(self) -> bool:
        return self._fd is not None and self._before is None

    def undo(self) -> None:
        """For a process about to end at once before it claimed the folder: the lock file as
        it was before this run, gone if this run made it."""
        if self._fd is None or self._before is None:
            return
        if self._created:
            self.path.unlink(missing_ok=True)
        else:
            self._write(self._before)

    def __exit__(self, *exc):
        if self._fd is not None:
            if self._before is not None:
                self._write(self._before)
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


def _count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def read_metrics(path: pathlib.Path) -> list[dict]:
    """The rows of a metrics.jsonl; a line cut short (by a kill), unreadable, or without a
    whole non-negative "step" is skipped."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and _count(row.get("step")) and all(
                isinstance(v, (int, float, str, bool, list, dict, type(None))) for v in row.values()):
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


class Tee:
    """A text stream that writes to ``stream`` and to an open log file (console output
    kept in the run folder)."""

    def __init__(self, stream, log):
        self.stream, self.log = stream, log

    def write(self, text: str) -> int:
        self.stream.write(text)
        try:
            self.log.write(text)
        except (OSError, ValueError):  # a full disk or a closed log never stops the run
            pass
        return len(text)

    def flush(self) -> None:
        self.stream.flush()
        try:
            self.log.flush()
        except (OSError, ValueError):
            pass


@contextlib.contextmanager
def console_log(run_dir: pathlib.Path, stream, lead: bool):
    """``stream`` and stderr copied into RUN_DIR/train.log while the run lives (process 0)."""
    if not lead:
        yield stream
        return
    with open(run_dir / TRAIN_LOG, "a") as log, contextlib.redirect_stderr(Tee(sys.stderr, log)):
        yield Tee(stream, log)
