"""SIGINT and SIGTERM as a stop request that the training loop honours between steps.

Schedulers (Slurm, Kubernetes) send SIGTERM before they kill a job; a user types Ctrl-C.
The first of either only asks to stop: the loop finishes the update in flight, writes a
checkpoint and the policy, and returns. A second one raises ``StopNow`` at once; every
file is written through a temporary file and a rename, so none is left half-written.
"""

import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_status(signum: int) -> int:
    """The status a shell reports for a process ended by ``signum`` (130, 143)."""
    return 128 + int(signum)


class StopNow(BaseException):
    """A second stop signal: leave now (a BaseException, so no ``except Exception``
    swallows it)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"{signal.Signals(signum).name} again: stopped at once; the files "
                         "written so far are complete")


class StopRequest:
    """A context manager: while entered, SIGINT and SIGTERM set ``signum`` (the first)
    instead of killing the process; a second signal raises ``StopNow``. Outside the main
    thread (where Python cannot install handlers) it installs nothing."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.signum: int | None = None
        self._previous = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise StopNow(signum)
        self.signum = signum
        try:
            print(f"{signal.Signals(signum).name}: stopping after this training step, once the "
                  "checkpoint and policy are written (again: stop at once)", file=self.stream, flush=True)
        except RuntimeError:  # the stream was being written when the signal came
            pass

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                previous = signal.signal(s, self._handle)
                self._previous[s] = signal.SIG_DFL if previous is None else previous
        return self

    def __exit__(self, *exc):
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        self._previous = {}
        return False
