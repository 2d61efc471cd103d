"""Runs in folders of their own, and signals at any moment, as a user's shell sees them:
train.py subprocesses on the smoke preset.

Two runs with default arguments leave two complete folders (runs/latest the newest); a
third into the first is refused and leaves it byte-identical, or with --overwrite holds
only its own files. SIGTERM during a cold compile ends the process within seconds, a
second SIGTERM crashes nothing, and the folder is resumable or empty.
"""

import hashlib
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from compile_cache import CACHE  # tests/ is on sys.path
from smoke_runs import ENV, ROOT

from mjx_landing.training import checkpoints

SHORT = ("--preset", "smoke", "--num-timesteps", "360", "--compile-cache", CACHE)  # two training steps
RUN_FILES = {"config.json", "metrics.jsonl", "policy.npz", "summary.json", "report.png", "checkpoints",
             "train.log", ".lock"}

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("run_folders")]


def train(cwd, *args, timeout=600):
    return subprocess.run([sys.executable, str(ROOT / "train.py"), *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=timeout)


def digest(folder: pathlib.Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_default_runs_get_folders_of_their_own_and_are_never_overwritten(tmp_path):
    for _ in range(2):
        done = train(tmp_path, *SHORT)
        assert done.returncode == 0, done.stderr[-2000:]
    runs = tmp_path / "runs"
    made = sorted(p for p in runs.iterdir() if not p.is_symlink())
    assert len(made) == 2 and all(p.name.startswith("smoke-s0-") for p in made), made
    for run in made:
        assert {p.name for p in run.iterdir()} == RUN_FILES, run
        assert "done: 360 steps" in (run / "train.log").read_text()
    assert (runs / "latest").resolve() == made[1].resolve()
    first = made[0]
    before = digest(first)
    refused = train(tmp_path, *SHORT, "--out", str(first))
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        f"error: {first} already holds files: choose a new --out, continue its run with --resume {first}, "
        "or give --overwrite to empty it first"], refused.stderr
    assert digest(first) == before
    (first / "tensorboard").mkdir()
    (first / "tensorboard" / "events.out.tfevents.stale").write_text("an earlier run's")
    third = train(tmp_path, *SHORT, "--seed", "7", "--out", str(first), "--overwrite")
    assert third.returncode == 0, third.stderr[-2000:]
    assert {p.name for p in first.iterdir()} == RUN_FILES  # no stale TensorBoard file
    assert '"seed": 7' in (first / "config.json").read_text()
    log = (first / "train.log").read_text()
    assert log.count("done: 360 steps") == 1  # only the third run's console output
    assert [s for s, _ in checkpoints.listed(first)] == [360]


def test_sigterm_during_a_cold_compile_ends_within_seconds_and_twice_crashes_nothing(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--preset", "smoke", "--out", str(out),
                             "--compile-cache", ""], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(5)
        assert proc.poll() is None, proc.communicate()
        sent = time.time()
        proc.send_signal(signal.SIGTERM)
        time.sleep(1)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
        took = time.time() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, (proc.returncode, stderr)  # not -11 (SIGSEGV), not 0
    assert took < 20, took
    assert "Traceback" not in stderr and "Fatal Python error" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith("SIGTERM"), stderr
    # Resumable, or cleanly empty: never a folder a resume refuses and a new run must overwrite.
    if out.exists() and any(out.iterdir()):
        assert checkpoints.listed(out), sorted(p.name for p in out.rglob("*"))
        resumed = train(tmp_path, "--resume", str(out))
        assert resumed.returncode == 0, resumed.stderr[-2000:]
