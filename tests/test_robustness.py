"""Non-finite physics, interruption (Ctrl-C, kill -9), determinism, and the physics under
extreme actions.

Every training run here is the same compiled program: the TINY config (4 envs, 5-step
episodes, 16 env steps an epoch) on ``nan_env.NaNInjectingEnv``, whose physics breaks at
step 2 of every left-turning task's episode. Two run in-process (seeds 0 and 1, one epoch);
two run in train.py's code path in a subprocess (``nan_env.DRIVER``, seed 0, 49 epochs) and
are stopped by SIGINT and SIGKILL. The first of them compiles; the others read XLA's
persistent compilation cache (the suite's, see conftest.py).
"""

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
from brax.training.agents.ppo import checkpoint as ppo_checkpoint

from mjx_landing import cli, export, inference, training, wrappers
from mjx_landing import constants as C
from mjx_landing import env as landing_env
from mjx_landing import physics as P
from mjx_landing.config import train_config_from_dict
from mjx_landing.env import LandingEnv
from nan_env import DRIVER, NaNInjectingEnv

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = ["--preset", "smoke", "--episode-length", "5", "--num-envs", "4", "--batch-size", "4",
        "--num-minibatches", "1", "--unroll-length", "2", "--num-updates-per-batch", "1",
        "--hidden-sizes", "8", "--num-eval-envs", "2", "--progress-lines", "0"]
EPOCH = 16  # env steps: batch 4 x unroll 2 x 1 minibatch = 8 a training step, 2 an epoch
ONE_EPOCH = ["--num-evals", "2", "--num-timesteps", str(EPOCH)]
MANY_EPOCHS = ["--num-evals", "50", "--num-timesteps", str(49 * EPOCH)]  # same epoch: same program


def tiny_train(out, *extra):
    """One epoch of TINY on NaNInjectingEnv, in-process; returns (TrainResult, policy arrays)."""
    cfg = cli.parse_train_args([*TINY, *ONE_EPOCH, "--out", str(out), "--compile-cache", "", *extra])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", NaNInjectingEnv)  # what training.train builds
        result = training.train(cfg)
    with np.load(out / "policy.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "metadata"}
    return result, arrays


def leaves_finite(tree) -> bool:
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def nonfinite_leaves(tree) -> list[str]:
    return [jax.tree_util.keystr(path) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]
            if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) and not np.all(np.isfinite(x))]


# --- 2. Non-finite physics ------------------------------------------------------------------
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
    """TINY trained in-process with seed 0 and with seed 1."""
    root = tmp_path_factory.mktemp("seeds")
    return {seed: tiny_train(root / f"seed{seed}", "--seed", str(seed)) for seed in (0, 1)}


def test_training_with_nonfinite_episodes_keeps_finite_params_and_logs_the_count(seeded_runs):
    result, arrays = seeded_runs[0]
    assert result.steps == EPOCH
    assert leaves_finite(result.params), "PPO parameters went non-finite"
    assert all(np.all(np.isfinite(a)) for a in arrays.values())
    rows = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [0, EPOCH]
    for r in rows:  # eval env 0 has task 0 (turn rate -pi/4): its episode breaks at step 2
        assert r["eval/episode_nonfinite"] == pytest.approx(0.5), r
        assert all(np.isfinite(v) for v in r.values()), r
    assert "training/policy_loss" in rows[-1]
    inference.load_policy(result.run_dir / "policy.npz", expected_observation_size=8)


def test_another_seed_gives_other_parameters(seeded_runs):
    (_, a), (_, b) = seeded_runs[0], seeded_runs[1]
    assert a.keys() == b.keys() and len(a) >= 4
    differing = [k for k in a if k.startswith("layer") and not np.array_equal(a[k], b[k])]
    assert differing, "seeds 0 and 1 trained identical policies"


# --- 3. Interruption ------------------------------------------------------------------------
def start_training(out):
    """train.py's code path (nan_env.DRIVER) on TINY for 49 epochs, in a subprocess."""
    cache = jax.config.jax_compilation_cache_dir or ""  # the suite's cache (conftest)
    args = [sys.executable, "-c", DRIVER, *TINY, *MANY_EPOCHS, "--out", str(out), "--compile-cache", cache]
    tests = str(pathlib.Path(__file__).resolve().parent)
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [tests, os.environ.get("PYTHONPATH")]))}
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def wait_for_first_epoch(proc, timeout=600) -> list[str]:
    """Reads stdout until the progress line of the first evaluation after step 0."""
    lines, deadline = [], time.time() + timeout
    for line in proc.stdout:
        lines.append(line)
        if " step " in line and " step 0/" not in line:
            return lines
        if time.time() > deadline:
            break
    proc.kill()
    raise AssertionError("no progress line after step 0:\n" + "".join(lines) + proc.stderr.read())


def no_stray_files(run_dir: pathlib.Path):
    """Every name a loader might read is a complete artefact; temporaries start with '.'."""
    top = {p.name for p in run_dir.iterdir() if not p.name.startswith(".")}
    assert top <= {"config.json", "metrics.jsonl", "policy.npz", "checkpoints"}, top
    if (run_dir / "checkpoints").exists():
        names = {p.name for p in (run_dir / "checkpoints").iterdir() if not p.name.startswith(".")}
        assert all(n.isdigit() for n in names), names


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A run sent SIGINT (Ctrl-C) once its first epoch is evaluated: (folder, status, stdout, stderr)."""
    out = tmp_path_factory.mktemp("sigint") / "run"
    proc = start_training(out)
    try:
        seen = wait_for_first_epoch(proc)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    return out, proc.returncode, "".join(seen) + rest, err


def test_sigint_saves_the_policy_and_exits_130(interrupted):
    out, rc, stdout, stderr = interrupted
    assert rc == cli.INTERRUPTED == 130, stderr
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("interrupted at step ") and f"policy saved to {out / 'policy.npz'}" in last
    step = int(last.split("interrupted at step ")[1].split(":")[0].replace(",", ""))
    assert step > EPOCH and step % EPOCH == 0  # stopped after the epoch it was in, not at once
    assert f"--resume {out}" in last
    policy = inference.load_policy(out / "policy.npz", expected_observation_size=8)
    assert policy.metadata["env_steps"] == step
    assert np.isfinite(policy.action(np.zeros(8))).all()
    assert training.checkpoints(out)[-1][0] == step  # the checkpoint --resume would take
    no_stray_files(out)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run sent SIGKILL half a second into its second epoch: its folder."""
    out = tmp_path_factory.mktemp("sigkill") / "run"
    proc = start_training(out)
    try:
        wait_for_first_epoch(proc)
        time.sleep(0.5)  # into the next epoch: writes of the next evaluation may be under way
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    return out


def test_sigkill_leaves_complete_loadable_files(killed):
    out = killed
    policy = inference.load_policy(out / "policy.npz", expected_observation_size=8)
    assert policy.metadata["env_steps"] >= EPOCH
    cfg = train_config_from_dict(json.loads((out / "config.json").read_text()))
    assert cfg.ppo.num_envs == 4 and cfg.env.episode_length == 5
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows[:2]] == [0, EPOCH]
    step, path = training.checkpoints(out)[-1]
    assert step >= EPOCH
    params = ppo_checkpoint.load(path.resolve())
    assert len(params) == 3 and leaves_finite(params)
    no_stray_files(out)


# --- 4. Determinism -------------------------------------------------------------------------
def test_same_seed_gives_identical_parameters(seeded_runs, interrupted, killed):
    """Seed 0 after one epoch: the in-process run's final policy and value function equal
    the step-16 checkpoints of the two subprocess runs (other processes, other schedules)."""
    result, arrays = seeded_runs[0]
    for run_dir in (interrupted[0], killed):
        saved = ppo_checkpoint.load((run_dir / "checkpoints" / f"{EPOCH:012d}").resolve())
        for x, y in zip(jax.tree.leaves(result.params), jax.tree.leaves(tuple(saved)), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        exported = export.policy_arrays(saved[0], saved[1])  # what policy.npz holds
        assert exported.keys() == arrays.keys()
        for k in arrays:
            np.testing.assert_array_equal(exported[k], arrays[k], err_msg=k)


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
