"""The suite's one smoke training run, shared by several test modules (see conftest.py).

A smoke training subprocess, checkpointing after every training step, is read line by line
while it runs and SIGKILLed as soon as its first evaluation is printed; then ``--resume``
finishes it. Tests of progress, resume, export and evaluation all read it.
"""

import json
import os
import pathlib
import re
import signal
import subprocess
import sys

from compile_cache import CACHE  # tests/ is on sys.path

from mjx_landing.training import checkpoints

ROOT = pathlib.Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")}
# smoke preset: 18 envs x 5 steps x 2 unrolls = 180 env steps per training step; its 20-step
# episodes end after 2 training steps, so an evaluation finishes every 360 steps: the
# evaluations of the policies of steps 0, 360, ..., 1800, the run ending at 2160.
# With the default preset's task jitter, so that it trains (and resumes) with it too.
TASK_JITTER = (0.05, 0.39)
TRAIN = ("train.py", "--preset", "smoke", "--tensorboard", "--progress-seconds", "0",
         "--checkpoint-every", "0.000001", "--task-jitter", *map(str, TASK_JITTER), "--compile-cache", CACHE)
STEP = 180  # env steps per training step
EVALUATED = [0, 360, 720, 1080, 1440, 1800]  # the steps of the policies evaluated
LAST = 2160
PROGRESS = re.compile(r"step ([\d,]+)/([\d,]+) \|.*\| ETA (\d+:\d\d:\d\d|\?) \| (.*)$")


def _steps(line):
    m = PROGRESS.search(line)
    return None if m is None else (int(m[1].replace(",", "")), int(m[2].replace(",", "")), m[3], m[4])


def _metrics(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]


def _checkpoint_steps(run_dir):
    return [step for step, _ in checkpoints.listed(run_dir)]


def start_killed_run(out):
    """A smoke training run, read line by line while it runs and SIGKILLed as soon as its
    first evaluation is printed (a checkpoint is written after every training step)."""
    proc = subprocess.Popen([sys.executable, *TRAIN, "--out", str(out)], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []  # (line, process still running when it was read)
    try:
        for line in proc.stdout:
            lines.append((line.rstrip("\n"), proc.poll() is None))
            parsed = _steps(line)
            if parsed and parsed[3].startswith("eval"):
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
        proc.stdout.close()
    return {"out": out, "lines": lines, "returncode": proc.returncode,
            "metrics": _metrics(out) if (out / "metrics.jsonl").exists() else [],
            "checkpoints": _checkpoint_steps(out)}


def resume_run(killed_run):
    out = killed_run["out"]
    proc = subprocess.run([sys.executable, "train.py", "--resume", str(out), "--progress-seconds", "5"],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return {"out": out, "stdout": proc.stdout}
