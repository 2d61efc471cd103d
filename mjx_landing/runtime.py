"""MJX's notice that its optional Warp back-end is missing, kept off the commands' stdout."""

import contextlib
import io
import sys

NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")
"""What ``import mujoco.mjx`` prints (on stdout) when ``warp-lang`` is not installed."""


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
