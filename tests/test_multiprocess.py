"""Two training processes on one CPU machine, joined through jax.distributed (gloo
collectives on 127.0.0.1), as a cluster's hosts are: up to a SIGTERM, the run they train
equals one process's on two devices (a resume on several hosts draws its environments
afresh); SIGTERM, a killed process and a missing one end the job in bounded time with
one line.
"""

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from compile_cache import CACHE  # tests/ is on sys.path

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = ["--preset", "smoke", "--num-envs", "18", "--batch-size", "18", "--num-minibatches", "2",
         "--progress-seconds", "0"]


def env_of(**extra) -> dict:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu", **extra}


def train(*args, **extra) -> subprocess.Popen:
    # A session of its own: nothing the job or its processes signal reaches the test's process.
    return subprocess.Popen([sys.executable, "-m", "mjx_landing.cli.train", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env_of(**extra),
                            start_new_session=True)


def params(run: pathlib.Path) -> dict:
    with np.load(run / "policy.npz") as f:
        return {k: f[k] for k in f.files if f[k].dtype.kind == "f"}


def wait_for(proc: subprocess.Popen, text: str, timeout: float = 600) -> str:
    """Lines of ``proc``'s stdout up to the first holding ``text``."""
    seen, deadline = [], time.time() + timeout
    while time.time() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return "".join(seen)
    raise AssertionError(f"{text!r} never printed: {''.join(seen)[-2000:]}")


def children(pid: int) -> list[int]:
    return [int(c) for c in pathlib.Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


@pytest.mark.slow
def test_two_processes_train_what_one_process_on_two_devices_trains_and_resume_after_sigterm(tmp_path):
    """As a cluster job meets them: two processes train what one process on two devices
    trains; SIGTERM saves one checkpoint; a resume with another process count is refused;
    the two processes resume the run and continue its count. One test, not two: on a CPU
    every start of process 1 compiles cold (about 50 s here; docs/cluster.md)."""
    two, one = tmp_path / "two", tmp_path / "one"
    job = train("--local-processes", "2", *SMOKE, "--num-timesteps", "1000000", "--compile-cache", CACHE,
                "--out", str(two))
    assert "process 1 of 2: training on 1 local cpu device(s)" in wait_for(job, "training episodes")
    job.send_signal(signal.SIGTERM)
    t = time.time()
    _, err = job.communicate(timeout=60)
    assert job.returncode == 143, err[-3000:]
    assert time.time() - t < 30
    saved = sorted((two / "checkpoints").iterdir())
    assert len(saved) == 1, saved
    step = json.loads((two / "summary.json").read_text())["steps"]
    assert step > 0
    stopped, stopped_rows = params(two), (two / "metrics.jsonl").read_text().splitlines()
    alone = train("--resume", str(two), "--num-timesteps", str(step + 720))
    _, err = alone.communicate(timeout=300)
    assert alone.returncode == 2
    assert err.strip().splitlines() == [
        "error: the run trained on 2 device(s) in 2 process(es); this resume has 1 in 1: resume it "
        "with the same --local-processes / --num-processes and --devices"]
    procs = [train("--local-processes", "2", "--resume", str(two), "--num-timesteps", str(step + 720)),
             train(*SMOKE, "--num-timesteps", str(step), "--compile-cache", CACHE, "--devices", "2",
                   "--out", str(one), XLA_FLAGS="--xla_force_host_platform_device_count=2")]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    assert f"(step {step:,})" in outs[0][0], outs[0][0]
    assert json.loads((two / "summary.json").read_text())["steps"] == step + 720
    assert sorted(os.listdir(two)) == sorted(os.listdir(one))  # one run folder, written once
    # The first `step` steps, both ways. Same keys per device, same tasks per device, same
    # reductions: the same numbers.
    b = params(one)
    assert stopped.keys() == b.keys() and b
    assert max(float(np.max(np.abs(stopped[k] - b[k]))) for k in b) <= 1e-5
    rows = [json.loads(line) for line in stopped_rows]
    rows_one = [json.loads(line) for line in (one / "metrics.jsonl").read_text().splitlines()]
    assert rows and len(rows_one) >= len(rows)
    # 10 evaluation environments, 5 on each process: each task's one episode counted once.
    for row in rows:
        assert [row[f"eval/task{i}/episodes"] for i in range(9)] + [row["eval/unseen/episodes"]] == [1.0] * 10
    timing = ("elapsed_s", "eval/seconds", "training/sps")
    assert rows == [o | {k: r[k] for k in timing} for o, r in zip(rows_one, rows)]


@pytest.mark.slow
def test_a_killed_process_ends_the_job_with_one_line_naming_it(tmp_path):
    job = train("--local-processes", "2", *SMOKE, "--num-timesteps", "1000000", "--compile-cache", CACHE,
                "--out", str(tmp_path / "run"))
    # Killed once both processes have joined and compile: the launcher, not the training step,
    # notices a dead process. (Waiting for training would add process 1's cold compile, ~50 s
    # here: on a CPU the compile cache serves process 0 alone, docs/cluster.md.)
    wait_for(job, "compiling the training program")
    os.kill(children(job.pid)[1], signal.SIGKILL)
    t = time.time()
    _, err = job.communicate(timeout=90)
    assert time.time() - t < 60
    assert job.returncode != 0
    assert "error: process 1 of 2 ended with status -9; stopping the others" in err.splitlines()


def test_a_missing_process_times_out_with_one_line_in_the_given_time(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t = time.time()
    proc = train("--preset", "smoke", "--out", str(tmp_path / "run"), "--coordinator", f"127.0.0.1:{port}",
                 "--num-processes", "2", "--process-id", "0", "--distributed-timeout", "3")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [
        f"error: process 0: not all 2 processes joined 127.0.0.1:{port} within --distributed-timeout 3 s "
        "(start every process with the same --coordinator and --num-processes, each with its own --process-id)"]
    assert time.time() - t < 3 + 30  # the bound, plus starting Python and importing JAX
