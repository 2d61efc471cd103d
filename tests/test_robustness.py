"""Non-finite physics, stopping by signal (SIGINT, SIGTERM, kill -9), exact resume, the
run folder's lock, damaged checkpoints, a folder that stops taking writes, determinism,
and the physics under extreme actions.

Every training run here is the same compiled program: the TINY config (4 envs, 5-step
episodes, 8 env steps a training step) on ``nan_env.NaNInjectingEnv``, whose physics
breaks at step 2 of every left-turning task's episode. Some run in-process; others run
train.py's code path in a subprocess (``nan_env.DRIVER``) and are sent signals. The first
of them compiles; the others read XLA's persistent compilation cache (the suite's).
"""

import dataclasses
import errno
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from assertions import assert_one_error_line
from nan_env import DRIVER, NaNInjectingEnv, slow_checkpoints_driver

from mjx_landing import constants as C
from mjx_landing import files
from mjx_landing.cli import train as train_cli
from mjx_landing.policy import inference
from mjx_landing.sim import plant as P
from mjx_landing.task import env as landing_env
from mjx_landing.task import wrappers
from mjx_landing.task.env import LandingEnv
from mjx_landing.training import checkpoints, loop, ppo, prepare, run_folder
from mjx_landing.training.config import train_config_from_dict

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ["--preset", "smoke", "--episode-length", "5", "--num-envs", "4", "--batch-size", "4",
        "--num-minibatches", "1", "--unroll-length", "2", "--num-updates-per-batch", "1",
        "--hidden-sizes", "8", "--eval-episodes", "1", "--progress-seconds", "0"]
STEP = 8  # env steps: batch 4 x unroll 2 x 1 minibatch; an evaluation's 5-step episodes take 3 steps
SHORT = ["--num-timesteps", str(6 * STEP)]  # evaluations of the policies of steps 0 and 24
LONG = 800  # env steps (100 training steps) that a signal cuts short


def cache() -> str:
    return jax.config.jax_compilation_cache_dir or ""  # the suite's (conftest)


def tiny_train(out, *extra):
    """TINY on NaNInjectingEnv through train.py's code path, in-process: (status, out)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)  # what training builds
        rc = train_cli.main([*TINY, "--out", str(out), "--compile-cache", cache(), *extra])
    return rc, out


def policy_arrays(out) -> dict:
    with np.load(out / "policy.npz") as z:
        return {k: z[k] for k in z.files if k != "metadata"}


def newest_learner(out):
    """(step, learner) of the run's newest checkpoint."""
    cfg = train_config_from_dict(json.loads((out / "config.json").read_text()))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)
        s = prepare.setup(dataclasses.replace(cfg, resume=None))
    step, path = checkpoints.listed(out)[-1]
    state, _ = checkpoints.load(path, prepare.template(s))
    return step, ppo.first_replica(state.learner)


def leaves_finite(tree) -> bool:
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def nonfinite_leaves(tree) -> list[str]:
    return [jax.tree_util.keystr(path) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]
            if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) and not np.all(np.isfinite(x))]


# --- 1. Non-finite physics ------------------------------------------------------------------
def test_a_nonfinite_env_ends_masked_and_counted_and_the_others_are_unaffected():
    env = wrappers.wrap_for_training(LandingEnv(), episode_length=400)
    batch, broken = 4, 2
    states = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    data = states.pipeline_state
    bad = states.replace(pipeline_state=data.replace(qvel=data.qvel.at[broken].set(jnp.nan)))
    step = jax.jit(env.step)
    actions = jnp.tile(jnp.array([0.3, -0.2, 0.1]), (batch, 1))
    clean, hit = step(states, actions), step(bad, actions)

    assert hit.done[broken] == 1 and hit.metrics["nonfinite"][broken] == 1
    assert hit.reward[broken] == 0.0
    assert all(float(hit.metrics[f"reward/{k}"][broken]) == 0.0 for k in ("field", "dock", "shaping"))
    for k in ("landed", "collided", "out_of_bounds"):
        assert hit.metrics[k][broken] == 0, k  # the break is counted once, as nonfinite
    assert nonfinite_leaves(hit) == []  # nothing NaN reaches PPO, the metrics or the next step
    # The broken environment starts afresh (FreshStartAutoReset), keeping its task.
    np.testing.assert_array_equal(hit.info["task"][broken], states.info["task"][broken])
    assert hit.info["policy_step"][broken] == 0 and hit.info["policy_step"][0] == 1
    # The others: bit for bit what they do without the broken neighbour.
    assert clean.metrics["nonfinite"].sum() == 0 and clean.done.sum() == 0
    others = np.arange(batch) != broken
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(clean)[0], jax.tree.leaves(hit)):
        a, b = np.asarray(a), np.asarray(b)
        if a.ndim and a.shape[0] == batch:
            np.testing.assert_array_equal(a[others], b[others], err_msg=jax.tree_util.keystr(path))
    # Keeps going: the next step of the batch is finite everywhere.
    after = step(hit, actions)
    assert nonfinite_leaves(after) == [] and after.metrics["nonfinite"].sum() == 0


@pytest.fixture(scope="module")
def seeded_runs(tmp_path_factory):
    """TINY trained in-process for six training steps with seed 0 and with seed 1."""
    root = tmp_path_factory.mktemp("seeds")
    return {seed: tiny_train(root / f"seed{seed}", *SHORT, "--seed", str(seed)) for seed in (0, 1)}


def test_training_with_nonfinite_episodes_keeps_finite_params_and_logs_the_count(seeded_runs):
    rc, out = seeded_runs[0]
    assert rc == 0
    step, learner = newest_learner(out)
    assert step == 6 * STEP
    assert leaves_finite(learner), "PPO parameters went non-finite"
    assert all(np.all(np.isfinite(a)) for a in policy_arrays(out).values())
    rows = run_folder.read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in rows] == [0, 3 * STEP]
    for r in rows:  # tasks 0, 3 and 6 of the 9 turn at -pi/4: their episodes break at step 2
        assert r["eval/episode_nonfinite"] == pytest.approx(3 / 9), r
        assert r["eval/unseen/landed"] == 0.0 and all(np.isfinite(v) for v in r.values()), r
    assert "training/policy_loss" in rows[-1]
    inference.load_policy(out / "policy.npz", expected_observation_size=8)


def test_another_seed_gives_other_parameters(seeded_runs):
    a, b = policy_arrays(seeded_runs[0][1]), policy_arrays(seeded_runs[1][1])
    assert a.keys() == b.keys() and len(a) >= 4
    differing = [k for k in a if k.startswith("layer") and not np.array_equal(a[k], b[k])]
    assert differing, "seeds 0 and 1 trained identical policies"


# --- 2. Stopping by signal, and exact resume ---------------------------------------------
def start_training(out, *extra, resume=False, driver=DRIVER):
    """train.py's code path (nan_env.DRIVER, or another ``driver``) on TINY, in a
    subprocess; with ``resume``, ``--resume out`` (the run's config.json gives the rest)."""
    flags = ["--resume", str(out)] if resume else [*TINY, "--out", str(out), "--compile-cache", cache()]
    args = [sys.executable, "-c", driver, *flags, *extra]
    tests = str(pathlib.Path(__file__).resolve().parent)
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [tests, os.environ.get("PYTHONPATH")]))}
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def run_to_end(out, *extra, resume=False) -> subprocess.CompletedProcess:
    proc = start_training(out, *extra, resume=resume)
    stdout, stderr = proc.communicate(timeout=600)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def wait_for_first_step(proc, timeout=600) -> list[str]:
    """Reads stdout until the line that says the first training step has ended."""
    lines, deadline = [], time.time() + timeout
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("compiled: the first training step ended"):
            return lines
        if time.time() > deadline:
            break
    proc.kill()
    raise AssertionError("no first training step:\n" + "".join(lines) + proc.stderr.read())


def signalled(out, signum, *extra, again=False):
    """TINY for LONG steps, sent ``signum`` after its first update (twice with ``again``):
    (status, seconds from the signal to the exit, stdout, stderr)."""
    proc = start_training(out, "--num-timesteps", str(LONG), *extra)
    try:
        seen = wait_for_first_step(proc)
        sent = time.time()
        proc.send_signal(signum)
        if again:
            proc.send_signal(signum)
        rest, err = proc.communicate(timeout=120)
        took = time.time() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, took, "".join(seen) + rest, err


def stopped_step(stderr: str) -> int:
    last = stderr.strip().splitlines()[-1]
    return int(last.split("stopped at step ")[1].split(";")[0].replace(",", ""))


def no_stray_files(run_dir: pathlib.Path):
    """Every name a loader might read is a complete artefact; temporaries start with '.'."""
    top = {p.name for p in run_dir.iterdir() if not p.name.startswith(".")}
    assert top <= {"config.json", "metrics.jsonl", "policy.npz", "summary.json", "report.png", "checkpoints",
                   "train.log"}, top
    if (run_dir / "checkpoints").exists():
        names = {p.name for p in (run_dir / "checkpoints").iterdir() if not p.name.startswith(".")}
        assert all(n.endswith(".npz") and n[:-4].isdigit() for n in names), names


@pytest.fixture(scope="module")
def sigterm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sigterm") / "run"
    rc, took, stdout, stderr = signalled(out, signal.SIGTERM)
    return {"out": out, "rc": rc, "took": took, "stdout": stdout, "stderr": stderr,
            "rows": run_folder.read_metrics(out / "metrics.jsonl")}


def test_sigterm_after_the_first_update_exits_143_within_seconds(sigterm_run):
    out, stderr = sigterm_run["out"], sigterm_run["stderr"]
    assert sigterm_run["rc"] == 143, stderr
    assert sigterm_run["took"] < 20, sigterm_run["took"]
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("SIGTERM: stopped at step ") and f"--resume {out}" in last, last
    step = stopped_step(stderr)
    assert 0 < step < LONG and step % STEP == 0  # after an update, long before the end
    assert checkpoints.listed(out)[-1][0] == step  # the checkpoint --resume will take
    policy = inference.load_policy(out / "policy.npz", expected_observation_size=8)
    assert policy.metadata["env_steps"] == step and np.isfinite(policy.action(np.zeros(8))).all()
    assert json.loads((out / "summary.json").read_text())["stopped_by"] == "SIGTERM"
    no_stray_files(out)


def test_sigint_exits_130_with_a_checkpoint(tmp_path):
    rc, took, _, stderr = signalled(tmp_path / "run", signal.SIGINT)
    assert rc == 130 and took < 20, stderr
    step = stopped_step(stderr)
    assert checkpoints.listed(tmp_path / "run")[-1][0] == step


def test_a_second_signal_stops_at_once_leaving_complete_files(tmp_path):
    rc, took, _, stderr = signalled(tmp_path / "run", signal.SIGTERM, again=True)
    assert rc == 143 and took < 20, stderr
    assert "Traceback" not in stderr, stderr
    no_stray_files(tmp_path / "run")
    for _, path in checkpoints.listed(tmp_path / "run"):
        with np.load(path) as z:  # complete zip archives
            assert "meta" in z.files
    if (tmp_path / "run" / "policy.npz").exists():
        inference.load_policy(tmp_path / "run" / "policy.npz")


@pytest.fixture(scope="module")
def resumed_after_sigterm(sigterm_run):
    proc = run_to_end(sigterm_run["out"], resume=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_resume_after_sigterm_continues_the_count_and_the_metrics(sigterm_run, resumed_after_sigterm):
    out = sigterm_run["out"]
    step = stopped_step(sigterm_run["stderr"])
    assert f"(step {step:,}): policy, value function, Adam state" in resumed_after_sigterm.stdout
    rows = run_folder.read_metrics(out / "metrics.jsonl")
    steps = [r["step"] for r in rows]
    assert steps[:len(sigterm_run["rows"])] == [r["step"] for r in sigterm_run["rows"]]  # kept as they were
    assert steps == sorted(set(steps)) and steps[-1] > step  # continued, no row twice
    assert steps == list(range(0, steps[-1] + 1, 3 * STEP))  # every evaluation, as one run has them
    assert checkpoints.listed(out)[-1][0] == LONG


def test_an_interrupted_and_resumed_run_equals_the_run_uninterrupted(sigterm_run, resumed_after_sigterm, tmp_path):
    """Parameters, Adam state and normaliser at step LONG, both ways (<= 1e-6)."""
    rc, whole = tiny_train(tmp_path / "whole", "--num-timesteps", str(LONG))
    assert rc == 0
    (step_a, a), (step_b, b) = newest_learner(whole), newest_learner(sigterm_run["out"])
    assert step_a == step_b == LONG
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b) > 10
    worst = max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
                for x, y in zip(leaves_a, leaves_b))
    assert worst <= 1e-6, worst
    assert run_folder.read_metrics(whole / "metrics.jsonl") and [
        r["step"] for r in run_folder.read_metrics(whole / "metrics.jsonl")
    ] == [r["step"] for r in run_folder.read_metrics(sigterm_run["out"] / "metrics.jsonl")]


# --- Checkpoints written beside the training, not in its way -----------------------------------
def test_training_steps_go_on_while_a_checkpoint_is_written(tmp_path):
    """Each write held until three training steps have ended after it began (or 5 s pass
    without one: the training has stopped or waits for the write): steps go on meanwhile.
    Held by the steps, not by a fixed time, so that a slow machine's steps cannot fail it."""
    real_save, real_step = checkpoints.save, loop.Trainer.step
    writes, steps = [], []

    def slow_save(*args):
        began = time.time()
        while sum(t > began for t in steps) < 3 and time.time() - max([began, *steps]) < 5.0:
            time.sleep(0.01)
        path = real_save(*args)
        writes.append((began, time.time()))
        return path

    def timed_step(self, *args):
        report = real_step(self, *args)
        steps.append(time.time())
        return report

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(checkpoints, "save", slow_save)
        mp.setattr(loop.Trainer, "step", timed_step)
        rc, out = tiny_train(tmp_path / "run", "--num-timesteps", str(LONG), "--checkpoint-every", "0.2")
    assert rc == 0 and len(writes) >= 2
    during = [sum(began < t < ended for t in steps) for began, ended in writes[:-1]]  # the last: the final one
    assert max(during) >= 3, (during, len(steps))
    assert checkpoints.listed(out)[-1][0] == LONG
    step, learner = newest_learner(out)
    assert step == LONG and leaves_finite(learner)


def test_sigterm_during_a_checkpoint_write_leaves_the_newest_readable(tmp_path):
    """SIGTERM while a (slowed) write is in flight: the run waits for it, writes its last
    checkpoint, exits 143, and the newest checkpoint reads back whole."""
    out = tmp_path / "run"
    proc = start_training(out, "--num-timesteps", str(LONG), "--checkpoint-every", "0.000001",
                          driver=slow_checkpoints_driver(2.0))
    try:
        for line in proc.stdout:
            if line.startswith("writing checkpoint"):
                in_flight = int(line.split()[-1])
                proc.send_signal(signal.SIGTERM)
                break
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    stopped = stopped_step(err)
    steps = [step for step, _ in checkpoints.listed(out)]
    assert in_flight in steps and steps[-1] == stopped >= in_flight  # the write in flight ended too
    cfg = train_config_from_dict(json.loads((out / "config.json").read_text()))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)
        s = prepare.setup(dataclasses.replace(cfg, resume=None))
    _, meta, path = checkpoints.load_latest(out, prepare.template(s), pytest.fail)
    assert meta["step"] == stopped and path.name == f"{stopped:012d}.npz"
    no_stray_files(out)


# --- 3. The lock, damaged checkpoints, a folder that stops taking writes ---------------------
def test_a_live_run_holds_its_folder(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    with run_folder.Lock(out):  # as a live run holds it
        rc, _ = tiny_train(out, *SHORT)
    assert_one_error_line(rc, capsys.readouterr().err, f"{out} is in use by a live training run (pid {os.getpid()})")
    assert not (out / "config.json").exists()  # nothing of the live run's was touched


@pytest.fixture(scope="module")
def three_checkpoints(tmp_path_factory):
    """TINY for six steps with a checkpoint after every step: the newest three kept."""
    out = tmp_path_factory.mktemp("ckpts") / "run"
    rc, _ = tiny_train(out, *SHORT, "--checkpoint-every", "0.000001")
    assert rc == 0 and [s for s, _ in checkpoints.listed(out)] == [4 * STEP, 5 * STEP, 6 * STEP]
    return out


def copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_a_damaged_newest_checkpoint_falls_back_to_the_one_before(three_checkpoints, tmp_path, capsys):
    out = copy_run(three_checkpoints, tmp_path / "run")
    newest = checkpoints.listed(out)[-1][1]
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # truncated by a crash
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)
        rc = train_cli.main(["--resume", str(out), "--num-timesteps", str(7 * STEP)])
    out_text, err = capsys.readouterr()
    assert rc == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning: checkpoint")]
    assert len(warnings) == 1 and f"{6 * STEP:012d}.npz is unreadable" in warnings[0], err
    assert f"resuming from the one before, {5 * STEP:012d}.npz" in warnings[0]
    assert f"(step {5 * STEP:,})" in out_text
    assert checkpoints.listed(out)[-1][0] == 7 * STEP


def test_a_multi_host_resume_restores_the_learner_and_draws_fresh_environments(three_checkpoints, tmp_path):
    """On several hosts a checkpoint holds process 0's environments only: a resumed process
    takes the learner (networks, Adam, normaliser), draws its environments afresh and
    evaluates the restored policy, not the freshly initialised one."""
    out = copy_run(three_checkpoints, tmp_path / "run")
    cfg = train_config_from_dict(json.loads((out / "config.json").read_text()))
    cfg = dataclasses.replace(cfg, resume=str(out), out=str(out))
    said = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)
        s = prepare.setup(cfg)
        saved, _ = checkpoints.load(checkpoints.listed(out)[-1][1], prepare.template(s))
        fresh = ppo.to_host(s.programs.init(*prepare.init_keys(s)))
        saved_run, meta, path = prepare.load_resumed(s, out)
        meta["book"]["processes"] = 2  # as if written by process 0 of a 2-process run
        mp.setattr(jax, "process_count", lambda: 2)
        started, book, begin = prepare.start(s, out, said.append, (saved_run, meta, path))
        state = ppo.to_host(started)  # before begin_evaluation, which donates it
        evaluated = ppo.to_host(s.programs.begin_evaluation(started, np.int32(0))).evaluation.policy
    assert book.step == 6 * STEP and "environments drawn afresh (several hosts)" in said[-1]
    assert begin  # no evaluation in flight was restored: one begins before the first step
    for a, b in zip(jax.tree.leaves(state.learner), jax.tree.leaves(saved.learner), strict=True):
        np.testing.assert_array_equal(a, b)
    restored = (saved.learner.normalizer, saved.learner.params.policy)
    for a, b in zip(jax.tree.leaves(evaluated), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(state.env.pipeline_state.qpos, fresh.env.pipeline_state.qpos)
    assert not np.array_equal(state.env.pipeline_state.qpos, saved.env.pipeline_state.qpos)


def test_no_usable_checkpoint_is_a_one_line_error(three_checkpoints, tmp_path, capsys):
    out = copy_run(three_checkpoints, tmp_path / "run")
    for _, path in checkpoints.listed(out):
        path.write_bytes(b"not a checkpoint")
    policy_before = (out / "policy.npz").read_bytes()
    rc = train_cli.main(["--resume", str(out)])
    assert_one_error_line(rc, capsys.readouterr().err, f"--resume {out}: no usable checkpoint in")
    assert (out / "policy.npz").read_bytes() == policy_before  # nothing lost


def test_a_folder_that_stops_taking_writes_is_a_one_line_error_and_keeps_the_last_files(tmp_path, capsys):
    """The disk fills up at the run's third checkpoint: one line, exit 2, and the policy and
    checkpoint written before it are whole."""
    real = files.atomic_write
    written = []

    def full_disk(path, write):
        if pathlib.Path(path).parent.name == "checkpoints":
            written.append(path)
            if len(written) == 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, write)

    out = tmp_path / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(files, "atomic_write", full_disk)
        rc, _ = tiny_train(out, *SHORT, "--checkpoint-every", "0.000001")
    err = capsys.readouterr().err
    assert_one_error_line(rc, err, f"cannot write to {out}: No space left on device; the policy and "
                                   f"checkpoint written before step {3 * STEP:,} are intact")
    assert [s for s, _ in checkpoints.listed(out)] == [STEP, 2 * STEP]
    step, learner = newest_learner(out)
    assert step == 2 * STEP and leaves_finite(learner)
    inference.load_policy(out / "policy.npz", expected_observation_size=8)
    no_stray_files(out)


# --- 5. Physics under extreme actions -------------------------------------------------------
PATTERNS = ("random", "plus", "minus", "alternating")


def test_extreme_actions_on_every_task_stay_finite_for_a_full_episode():
    """9 tasks x 4 action patterns, 400 policy steps each (8000 physics steps), one scan.

    Episodes are not cut at their end: every environment keeps stepping for the whole
    400 steps (the drone pressed into the floor, the UGV or flown far off at full action),
    and none may ever need the non-finite rollback.
    """
    env = LandingEnv()
    steps = env.config.episode_length
    tasks = jnp.asarray(C.TRAINING_TASKS, dtype=jnp.float32)
    n_t, n_p = len(C.TRAINING_TASKS), len(PATTERNS)
    task_b = jnp.repeat(tasks, n_p, axis=0)  # (36, 2): env i has task i // 4, pattern i % 4
    pattern_b = jnp.tile(jnp.arange(n_p), n_t)

    def action(t, key):
        random = jax.random.uniform(key, (n_t * n_p, 3), minval=-1.0, maxval=1.0)
        sign = jnp.where(t % 2 == 0, 1.0, -1.0)
        fixed = jnp.stack([jnp.ones(3), -jnp.ones(3), sign * jnp.ones(3)])  # plus, minus, alternating
        return jnp.where((pattern_b == 0)[:, None], random, fixed[jnp.maximum(pattern_b - 1, 0)])

    @jax.jit
    def run(key):
        states = jax.vmap(env.reset_with_task)(jax.random.split(key, n_t * n_p), task_b)

        def body(carry, t):
            states, key = carry
            key, sub = jax.random.split(key)
            states = jax.vmap(env.step)(states, action(t, sub))
            data = states.pipeline_state
            record = {
                "physics_finite": jax.vmap(P.is_finite)(data),
                "obs_finite": jnp.all(jnp.isfinite(states.obs), axis=-1),
                "reward_finite": jnp.isfinite(states.reward),
                "nonfinite": states.metrics["nonfinite"],
                "ended": states.done,
                "height": states.pipeline_state.qpos[:, env.physics.ids.drone_qpos + 2],
            }
            return (states, key), record

        _, records = jax.lax.scan(body, (states, key), jnp.arange(steps))
        return records

    rec = jax.tree.map(np.asarray, run(jax.random.PRNGKey(0)))
    assert rec["nonfinite"].shape == (steps, n_t * n_p)
    label = lambda i: f"task {C.TRAINING_TASKS[i // n_p]}, {PATTERNS[i % n_p]} actions"
    for name in ("physics_finite", "obs_finite", "reward_finite"):
        bad = np.flatnonzero(~rec[name].all(axis=0))
        assert bad.size == 0, f"{name} failed for " + "; ".join(label(i) for i in bad)
    bad = np.flatnonzero(rec["nonfinite"].any(axis=0))
    assert bad.size == 0, "non-finite rollback needed for " + "; ".join(label(i) for i in bad)
    # The patterns did push the physics: +1 climbs away, -1 ends on the ground.
    plus, minus = pattern_b == 1, pattern_b == 2
    assert rec["height"][-1][np.asarray(plus)].min() > 10.0
    assert rec["ended"][:, np.asarray(minus)].any(axis=0).all()


def test_the_final_checkpoint_is_written_before_summary_json(tmp_path):
    """finish() waits for the last checkpoint (slowed to 1 s) before it writes summary.json."""
    real_save, real_json = checkpoints.save, files.write_json
    seen = []

    def slow_save(*args):
        time.sleep(1.0)
        return real_save(*args)

    def write_json(path, obj):
        if pathlib.Path(path).name == "summary.json":
            seen.append([s for s, _ in checkpoints.listed(pathlib.Path(path).parent)])
        return real_json(path, obj)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(checkpoints, "save", slow_save)
        mp.setattr(files, "write_json", write_json)
        rc, out = tiny_train(tmp_path / "run", *SHORT)
    assert rc == 0 and len(seen) == 1 and seen[0][-1:] == [6 * STEP], seen
