"""Files written whole or not at all, and folders proved writable before a run needs them."""

import json
import os
import pathlib
import tempfile


def writable_folder(folder) -> str | None:
    """Creates ``folder`` if needed and proves it writable: None, or why not (one line)."""
    folder = pathlib.Path(folder).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        return str(e.strerror or e)
    return None


def atomic_write(path: pathlib.Path, write) -> None:
    """Calls ``write(file)`` on a temporary file beside ``path``, then renames it into place."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
        sync_folder(path.parent)  # the rename itself survives a power cut
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def sync_folder(folder: pathlib.Path) -> None:
    """Flushes ``folder``'s entries (a rename into it) to the disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json(path, obj) -> None:
    """``obj`` as indented JSON, atomically (the folder is created if needed)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2) + "\n").encode()))
