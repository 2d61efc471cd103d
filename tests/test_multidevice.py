"""Several devices and hosts, on a CPU.

One training subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``: PPO
splits the environments over 2 devices and the run folder holds a loadable policy. The
multi-host flags are checked in-process with ``jax.distributed.initialize`` replaced by a
recorder (their validation, that the initialisation comes before anything starts a JAX
backend, that a process other than 0 writes nothing); one short subprocess then calls the
real ``jax.distributed.initialize`` (a single process on 127.0.0.1) to show that importing
the package starts no backend. The 2-GPU speed-up (``mjx-landing-bench --devices
1 2``) needs a machine with two GPUs and is not measured here.
"""

import dataclasses
import io
import json
import os
import pathlib
import socket
import subprocess
import sys
import threading

import jax
import numpy as np
import pytest
from assertions import assert_one_error_line  # tests/ is on sys.path
from compile_cache import CACHE

from mjx_landing.bench import sweep
from mjx_landing.cli import bench as bench_cli
from mjx_landing.cli import train as train_cli
from mjx_landing.policy import inference
from mjx_landing.training import checkpoints, hosts, loop
from mjx_landing.training.config import PRESETS, TrainConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent


def run_script(*args, env=None, timeout=900):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu", **(env or {})}
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env)


def two_host_devices() -> dict:
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    return {"XLA_FLAGS": flags.strip()}


# --- Two devices, one training run -----------------------------------------------------------
@pytest.mark.slow
def test_smoke_training_on_two_devices_writes_a_loadable_policy(tmp_path):
    # 18 envs -> 9 per device; batch 18 x 2 minibatches = 2 unrolls of every env per update,
    # 9 trajectories of each device's share per minibatch; 10 evaluation episodes, 5 a device.
    out = tmp_path / "run"
    proc = run_script("train.py", "--preset", "smoke", "--num-envs", "18", "--batch-size", "18",
                      "--num-minibatches", "2", "--devices", "2", "--progress-seconds", "0",
                      "--out", str(out), "--compile-cache", CACHE, env=two_host_devices())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "training on 2 cpu device(s), 18 envs + 10 evaluation envs" in proc.stdout, proc.stdout
    policy = inference.load_policy(out / "policy.npz", expected_observation_size=8)
    assert policy.action(np.zeros(8)).shape == (3,)
    assert np.all(np.isfinite(policy.action(np.ones((4, 8)))))
    saved = json.loads((out / "config.json").read_text())
    assert saved["devices"] == 2 and saved["ppo"]["num_envs"] == 18
    summary = json.loads((out / "summary.json").read_text())
    assert summary["device"]["count"] == 2 and summary["steps"] == policy.metadata["env_steps"] == 2160
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    # every evaluation counted the 9 training tasks' episodes of both devices
    assert len(rows) >= 3 and all(r["eval/episodes"] == 9 for r in rows)
    assert checkpoints.listed(out), "no checkpoint written"


# --- Multi-host flags, in-process (no real jax.distributed.initialize) ------------------------
class Tripwire(Exception):
    pass


@pytest.fixture
def fake_initialize(monkeypatch):
    """jax.distributed.initialize records its arguments and the order of calls, then stops
    the run; the config check (which starts the JAX backend) records itself too."""
    calls = []

    def initialize(**kwargs):
        calls.append(("initialize", kwargs))
        raise Tripwire("initialize reached")

    real_check = loop.check

    def check(*args):
        calls.append(("validate", None))
        return real_check(*args)

    monkeypatch.setattr(jax.distributed, "initialize", initialize)
    monkeypatch.setattr(jax.distributed, "is_initialized", lambda: False)
    monkeypatch.setattr(loop, "check", check)
    return calls


DISTRIBUTED_CASES = {
    "coordinator alone": (["--coordinator", "10.0.0.1:1234"],
                          "--coordinator given without --num-processes and --process-id"),
    "ids without coordinator": (["--num-processes", "2", "--process-id", "1"],
                                "--num-processes and --process-id given without --coordinator"),
    "coordinator without port": (["--coordinator", "10.0.0.1", "--num-processes", "2", "--process-id", "0"],
                                 "--coordinator must be HOST:PORT"),
    "bad port": (["--coordinator", "10.0.0.1:99999", "--num-processes", "2", "--process-id", "0"],
                 "--coordinator must be HOST:PORT"),
    "id out of range": (["--coordinator", "h:1234", "--num-processes", "2", "--process-id", "2"],
                        "--process-id 2 must be below --num-processes 2"),
    "no processes": (["--distributed", "--num-processes", "0"], "--num-processes must be at least 1"),
    "negative id": (["--distributed", "--process-id", "-1"], "--process-id must be 0 or more"),
}


@pytest.mark.parametrize("argv, fragment", DISTRIBUTED_CASES.values(), ids=DISTRIBUTED_CASES.keys())
def test_bad_multi_host_flags_are_one_line_errors(argv, fragment, tmp_path, capsys, fake_initialize):
    rc = train_cli.main([*argv, "--out", str(tmp_path / "run"), "--compile-cache", ""])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)
    assert not any(name == "initialize" for name, _ in fake_initialize)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv, expected", [
    (["--coordinator", "10.0.0.1:1234", "--num-processes", "2", "--process-id", "1"],
     {"coordinator_address": "10.0.0.1:1234", "num_processes": 2, "process_id": 1}),
    (["--distributed"], {"coordinator_address": None, "num_processes": None, "process_id": None}),
], ids=["explicit", "detected"])
def test_initialize_comes_before_validation(argv, expected, tmp_path, fake_initialize):
    with pytest.raises(Tripwire):
        train_cli.main([*argv, "--out", str(tmp_path / "run"), "--compile-cache", ""])
    # validate (the backend) not yet reached; the time-outs come from --distributed-timeout
    assert [(name, {k: kw[k] for k in expected}) for name, kw in fake_initialize] == [("initialize", expected)]
    assert fake_initialize[0][1]["heartbeat_timeout_seconds"] == TrainConfig().distributed_timeout


def test_initialize_leaves_no_watchdog_behind_whatever_it_raises(tmp_path, fake_initialize):
    """The watchdog that ends a process whose peers never join is cancelled however
    initialize ends: left running, it would end this process --distributed-timeout later."""
    before = set(threading.enumerate())
    with pytest.raises(Tripwire):  # an exception initialize's own handler does not expect
        train_cli.main(["--coordinator", "10.0.0.1:1234", "--num-processes", "2", "--process-id", "1",
                        "--out", str(tmp_path / "run"), "--compile-cache", ""])
    started = [t for t in threading.enumerate() if t not in before and isinstance(t, threading.Timer)]
    for t in started:
        t.join(2)
    alive = [t for t in started if t.is_alive()]
    for t in alive:  # this test's process goes on either way
        t.cancel()
    assert not alive


def test_single_process_run_does_not_initialize(fake_initialize):
    assert hosts.initialize(PRESETS["smoke"]) is False
    assert fake_initialize == []


def test_failed_initialize_is_one_line(tmp_path, capsys, monkeypatch, fake_initialize):
    def refuse(**kwargs):
        raise ValueError("coordinator_address should be defined.")

    monkeypatch.setattr(jax.distributed, "initialize", refuse)
    rc = train_cli.main(["--distributed", "--out", str(tmp_path / "run"), "--compile-cache", ""])
    assert_one_error_line(rc, capsys.readouterr().err,
                          "jax.distributed.initialize failed: coordinator_address should be defined. "
                          "(no Slurm, Open MPI or TPU cluster")


def test_resume_does_not_inherit_the_launch(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    cfg = dataclasses.replace(PRESETS["smoke"], coordinator="10.0.0.1:1234", num_processes=2,
                              process_id=0, distributed=True)
    (run / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
    resumed = train_cli.parse_train_args(["--resume", str(run), "--process-id", "1"])
    assert (resumed.coordinator, resumed.num_processes, resumed.process_id, resumed.distributed) == (None, None, 1, False)


def test_other_processes_write_nothing(tmp_path, monkeypatch):
    """A process that is not process 0 trains (the smoke run's program) and writes no
    file: no run folder, config, metrics, policy, checkpoint, summary or TensorBoard."""
    monkeypatch.setattr(hosts, "is_lead", lambda: False)
    out = tmp_path / "run"
    cfg = dataclasses.replace(PRESETS["smoke"], out=str(out), compile_cache=CACHE, tensorboard=True,
                              checkpoint_every=0.000001)
    stream = io.StringIO()
    result = loop.train(cfg, stream=stream)
    assert not out.exists(), sorted(p.name for p in out.rglob("*"))
    assert stream.getvalue().startswith("process 0 of 1: training on 1 local cpu device(s)")
    assert result.steps == 2160 and result.summary["evaluations"] >= 3


# --- The real jax.distributed.initialize, one process ------------------------------------------
def test_real_initialize_runs_before_any_backend(tmp_path):
    """A single-process distributed run on 127.0.0.1: initialize succeeds (no import started
    a backend: JAX would refuse), JAX's distributed system is up, then the check that needs
    the backend (the devices visible) rejects the config as usual."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = ("import sys, jax\n"
              "from mjx_landing.cli import train\n"
              "rc = train.main(sys.argv[1:])\n"
              "print('distributed initialized:', jax.distributed.is_initialized())\n"
              "sys.exit(rc)\n")
    proc = run_script("-c", script, "--preset", "smoke", "--coordinator", f"127.0.0.1:{port}",
                      "--num-processes", "1", "--process-id", "0", "--devices", "4",
                      "--out", str(tmp_path / "run"), "--compile-cache", "", timeout=120)
    assert_one_error_line(proc.returncode, proc.stderr, "--devices 4 asked for, but only 1 cpu device(s)")
    assert "distributed initialized: True" in proc.stdout, proc.stdout


# --- The benchmark's device sweep --------------------------------------------------------------
def test_bench_sweeps_devices_and_reports_the_scaling(monkeypatch, capsys):
    """``--devices 1 2``: a train line per device count, then train_scaling (2-device rate /
    1-device rate). bench_train is replaced: the plumbing, not the speed, is under test."""
    rates = {1: 1000.0, 2: 1900.0}

    def fake_bench_train(base_cfg, num_envs, args, devices):
        return {"value": rates[devices], "unit": "env steps/s", "devices": devices, "compile_s": 1.0,
                "compiling_calls": {"training_step": 1, "begin_evaluation": 1}}

    monkeypatch.setattr(jax, "local_device_count", lambda: 2)
    monkeypatch.setattr(sweep, "batch_sharding", lambda n: None)
    monkeypatch.setattr(sweep, "bench_train", fake_bench_train)
    # 8 envs and 8 evaluation episodes a task: a batch the CPU LAPACK refusal accepts
    assert bench_cli.main(["--figures", "train", "--num-envs", "8", "--eval-episodes", "8", "--devices", "1", "2"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    train = [(r["devices"], r["value"]) for r in rows if r["figure"] == "train"]
    assert train == [(1, 1000.0), (2, 1900.0)]
    (scaling,) = [r for r in rows if r["figure"] == "train_scaling"]
    assert scaling["devices"] == 2 and scaling["reference_devices"] == 1 and scaling["num_envs"] == 8
    assert scaling["value"] == pytest.approx(1.9) and scaling["efficiency"] == pytest.approx(0.95)
    assert bench_cli.main(["--figures", "train", "--devices", "3"]) == 2  # 2 devices visible
    assert "--devices must be between 1 and 2" in capsys.readouterr().err


def test_a_second_process_places_its_environments_by_the_global_device_index(monkeypatch):
    """Under ``pmap`` on several hosts the axis index is already global: process 1's first
    device is device ``local_devices`` of the run, and its environments' offset is that
    index times the batch, nothing added for the process (it would count it twice)."""
    from mjx_landing.task import wrappers

    monkeypatch.setattr(jax, "process_index", lambda: 1)  # as process 1 of 2 sees itself
    offsets = jax.pmap(lambda _: wrappers.batch_offset(4), axis_name=wrappers.PMAP_AXIS)(np.zeros(1))
    assert int(offsets[0]) == 0  # axis index 0 here: on two hosts it would be this device's global index
    assert int(jax.jit(lambda: wrappers.batch_offset(4))()) == 0  # outside pmap: one device
    tasks = wrappers.balanced_task_indices(6, 3, offset=4 * 1)  # device 1 of the run, 4 envs each
    np.testing.assert_array_equal(tasks, [1, 2, 0, 1, 2, 0])
