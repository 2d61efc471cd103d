"""Training end to end: the npz export against Brax's inference, the stop at a target,
evaluation that ends with its episodes, and programs built once."""

import dataclasses
import json
import re
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks
from first_actions import first_actions

from mjx_landing import runtime
from mjx_landing.cli import train as train_cli
from mjx_landing.evaluation import rollout
from mjx_landing.policy import export, inference, jax_policy
from mjx_landing.task import env as landing_env
from mjx_landing.task import scores
from mjx_landing.training import ppo, prepare, report
from mjx_landing.training.config import PRESETS

# One xdist worker runs every module that reads the suite's smoke training run.
pytestmark = pytest.mark.xdist_group("smoke_run")

ROOT = pathlib.Path(__file__).resolve().parent.parent


def run_script(*args, timeout=900):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture(scope="module")
def smoke_run(killed_run, resumed_run):
    """The suite's smoke run (conftest.py): killed after its first checkpoint, then resumed."""
    return resumed_run["out"], "\n".join(line for line, _ in killed_run["lines"])


def test_npz_actions_equal_brax_inference(tmp_path):
    nets = ppo.make_networks(8, 3, PRESETS["default"].ppo)
    policy_params = nets.policy_network.init(jax.random.PRNGKey(0))
    value_params = nets.value_network.init(jax.random.PRNGKey(1))
    norm = running_statistics.init_state(jax.ShapeDtypeStruct((8,), jnp.float32))
    batch = jax.random.normal(jax.random.PRNGKey(2), (512, 8)) * 3.0 + 1.0
    norm = running_statistics.update(norm, batch)
    params = (norm, policy_params, value_params)
    brax_policy = ppo_networks.make_inference_fn(nets)(params, deterministic=True)

    path = tmp_path / "policy.npz"
    meta = {"activation": "relu", "action_size": 3, "action_limit": 0.2, "observation_size": 8}
    export.save_policy(path, norm, policy_params, meta)
    loaded = inference.load_policy(path, expected_observation_size=8)

    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (1000, 8)) * 2.0)
    with jax.default_matmul_precision("highest"):
        expected = np.asarray(brax_policy(jnp.asarray(obs), jax.random.PRNGKey(0))[0])
        from_jax = np.asarray(jax_policy.jax_policy(loaded)(jnp.asarray(obs)))
    np.testing.assert_allclose(loaded.action(obs), expected, atol=1e-5)
    np.testing.assert_allclose(from_jax, expected, atol=1e-5)
    np.testing.assert_allclose(loaded.offset(obs), 0.2 * expected, atol=1e-5)
    assert np.abs(expected).max() <= 1.0


def test_smoke_training_writes_a_loadable_policy(smoke_run):
    out, stdout = smoke_run
    assert "step" in stdout and "ETA" in stdout
    policy = inference.load_policy(out / "policy.npz", expected_observation_size=8)
    assert policy.metadata["observation_names"][6:] == ["cmd_speed", "cmd_turn_rate"]
    assert policy.metadata["action_limit"] == 0.2
    assert len(policy.metadata["training_tasks"]) == 9
    assert policy.action(np.zeros(8)).shape == (3,)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) >= 2 and all("eval/episode_landed" in r for r in rows)
    assert policy.metadata["env_steps"] == 2160  # no target: the last learner
    assert json.loads((out / "config.json").read_text())["ppo"]["num_envs"] == 18


def test_no_program_is_built_twice(smoke_run):
    """Over six evaluations and twelve training steps (and a resume), the training step and
    the evaluation's start each built their program once, in each process."""
    out, _ = smoke_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["compiling_calls"] == {"training_step": 1, "begin_evaluation": 1}, summary
    assert summary["evaluations"] >= 3


def test_eval_prints_the_table_and_writes_json(smoke_run, tmp_path):
    out, _ = smoke_run
    js = tmp_path / "eval.json"
    proc = run_script("eval.py", "--policy", str(out / "policy.npz"), "--episodes", "2",
                      "--json", str(js))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "success" in proc.stdout and "(0.25, +0.500)" in proc.stdout
    assert "Failed to import" not in proc.stdout  # MJX's notice that Warp is absent stays off stdout
    assert re.search(r"compiled in \d+\.\d s", proc.stdout)  # the rollout's compile, timed
    assert "note: evaluating with the 20-step" in proc.stdout  # smoke episodes: time-outs expected
    rows = json.loads(js.read_text())["tasks"]
    assert len(rows) == 10 and rows[-1]["task"] == [0.25, 0.5]
    for r in rows:
        total = r["success_pct"] + r["collided_pct"] + r["out_of_bounds_pct"] + r["timed_out_pct"]
        assert total == pytest.approx(100.0 - r["nonfinite_pct"])


def test_eval_summary_counts_a_landing_once():
    """A drone started 3 cm over the parked pad and pushed down lands within a second."""
    import math

    from mjx_landing.task.config import EnvConfig
    from mjx_landing.task.env import LandingEnv

    env = LandingEnv(EnvConfig(episode_length=12, start_radius=0.03, start_elevation=math.pi / 2,
                               start_deviation=0.0, tasks=((0.0, 0.0),)))
    down = lambda obs: jnp.array([0.0, 0.0, -1.0])
    tasks = jnp.zeros((2, 2))
    _, records, _ = jax.jit(lambda t, k: rollout.rollout(env, down, t, k))(
        tasks, jax.random.split(jax.random.PRNGKey(0), 2)
    )
    (row,) = scores.summarise([(0.0, 0.0)], jax.tree.map(np.asarray, records), episodes=2)
    assert row["success_pct"] == 100.0
    assert 0.4 <= row["time_to_land_s"] <= 1.2  # t_land = 0.4 s plus the short descent
    assert row["touchdown_offset_m"] < 0.05


def test_the_rollout_stops_once_its_episodes_ended_and_records_what_a_full_one_does():
    """Episodes that land within a second of a 60-step episode: the rollout steps one
    20-step segment (and one step for the frozen state), not 60, and its records equal
    those of the rollout that steps all 60."""
    import math

    from mjx_landing.task.config import EnvConfig
    from mjx_landing.task.env import LandingEnv

    env = LandingEnv(EnvConfig(episode_length=60, start_radius=0.03, start_elevation=math.pi / 2,
                               start_deviation=0.0, tasks=((0.0, 0.0),)))
    calls = {True: 0, False: 0}

    def down(stop):
        def act(obs):
            jax.debug.callback(lambda: calls.__setitem__(stop, calls[stop] + 1))
            return jnp.array([0.0, 0.0, -1.0])
        return act

    tasks, keys = jnp.zeros((2, 2)), jax.random.split(jax.random.PRNGKey(1), 2)
    runs = {stop: jax.tree.map(np.asarray, jax.jit(
        lambda t, k, stop=stop: rollout.rollout(env, down(stop), t, k, stop_when_ended=stop))(tasks, keys))
        for stop in (True, False)}
    assert calls[True] * 2 < calls[False]  # 21 policy steps against 61 (per episode or per batch)
    _, records, _ = runs[True]
    assert records["drone"].shape[0] == 60 and records["done"][-1].min() > 0  # every episode ended
    flat = [jax.tree_util.tree_flatten_with_path(r) for r in runs.values()]
    for (path, early), (_, full) in zip(flat[0][0], flat[1][0]):
        np.testing.assert_array_equal(early, full, err_msg=jax.tree_util.keystr(path))


# --- The stop at a target, and evaluations that end with their episodes ----------------------
# With --boundary 1 every episode, started 3 m away, is out of bounds at its first policy
# step: each evaluation ends within the training step it began in (10 policy steps).
NEAR_BOUNDARY = ["--preset", "smoke", "--boundary", "1.0", "--progress-seconds", "0", "--num-timesteps", "540"]


def short_run(tmp_path, name, *flags):
    from compile_cache import CACHE

    out = tmp_path / name
    rc = cli_main([*NEAR_BOUNDARY, *flags, "--out", str(out), "--compile-cache", CACHE])
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return rc, out, rows, json.loads((out / "summary.json").read_text())


def cli_main(argv):
    return train_cli.main(argv)


def test_a_target_of_zero_stops_after_the_first_evaluation(tmp_path):
    rc, out, rows, summary = short_run(tmp_path, "zero", "--target-success", "0")
    assert rc == 0
    assert summary["target_reached"] is True and summary["target_success"] == 0.0
    assert summary["steps_to_target"] == 0 and summary["steps"] == 180  # one training step
    assert 0 < summary["time_to_target_s"] <= summary["wall_s"]
    for key in ("compile_s", "train_s", "eval_s", "device", "num_envs", "seed", "versions"):
        assert key in summary, key
    assert [r["step"] for r in rows] == [0]
    # the evaluation counted each of its 10 episodes once, at the step it ended
    assert rows[0]["eval/episodes"] == 9 and rows[0]["eval/avg_episode_length"] == 1.0
    assert rows[0]["eval/episode_out_of_bounds"] == 1.0 and rows[0]["eval/seen_at_step"] == 180
    assert inference.load_policy(out / "policy.npz").metadata["env_steps"] == 0


def test_a_run_stopped_at_its_target_trains_on_when_resumed_without_one(tmp_path):
    """docs/training.md: ``--resume RUN --target-success None --num-timesteps N`` trains past the target."""
    from compile_cache import CACHE

    _, out, _, summary = short_run(tmp_path, "zero", "--target-success", "0")
    assert summary["steps"] == 180
    rc = cli_main(["--resume", str(out), "--target-success", "None", "--num-timesteps", "720",
                   "--compile-cache", CACHE])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["target_success"] is None and summary["steps"] == 720
    assert inference.load_policy(out / "policy.npz").metadata["env_steps"] == 720  # no target: the last learner


def test_confirmations_judge_one_policy_until_their_count_across_a_resume(tmp_path):
    """``--target-confirmations 3``: a target of 0 passes every evaluation, so the first
    snapshot (step 0) is judged twice more while training goes on, and the run ends with
    its third pass, keeping that snapshot; a run cut after two passes keeps its streak."""
    from compile_cache import CACHE

    rc, out, rows, summary = short_run(tmp_path, "streak", "--target-success", "0", "--target-confirmations", "3",
                                       "--num-timesteps", "360")
    assert rc == 0 and summary["target_confirmations"] == 3
    assert summary["target_reached"] is False and [r["step"] for r in rows] == [0, 0]
    assert [r["eval/seen_at_step"] for r in rows] == [180, 360]
    assert [r["eval/passes_in_row"] for r in rows] == [1, 2] and rows[0]["eval/confirmations"] == 3
    assert "eval of step 0: target met on 9/9 tasks (2 of 3 evaluations in a row)" in (out / "train.log").read_text()
    fig = report.figure(report.read(out))  # its evaluations share a step: their bars keep a width
    bars = [p for ax in fig.axes if ax.get_label() == "endings" for p in ax.patches]
    assert bars and all(p.get_width() > 0 for p in bars)
    runtime.pyplot().close(fig)
    rc = cli_main(["--resume", str(out), "--num-timesteps", "1440", "--compile-cache", CACHE])
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 0 and summary["target_reached"] is True
    assert summary["steps_to_target"] == 0 and summary["steps"] == 540 and summary["evaluations"] == 3
    assert inference.load_policy(out / "policy.npz").metadata["env_steps"] == 0


def test_an_unreachable_target_runs_to_the_end_and_says_so(tmp_path):
    rc, out, rows, summary = short_run(tmp_path, "never", "--target-success", "0.5", "--eval-episodes", "8",
                                       "--target-margin", "0.2")
    assert rc == 0 and summary["target_margin"] == 0.2
    assert summary["target_reached"] is False and summary["time_to_target_s"] is None
    assert summary["steps_to_target"] is None and summary["steps"] == 540
    assert [r["step"] for r in rows] == [0, 180, 360]  # one evaluation a training step
    # 2 rows a task, 4 one-step episodes each: all 72 of the training tasks' end in the step
    assert all(r["eval/episodes"] == 72 and r["eval/avg_episode_length"] == 1.0 for r in rows)
    assert all(r["eval/tasks_passed"] == 0 and r["eval/landings_needed"] == 6 for r in rows)  # 7 at 0.03


# --- The stop rule's "every training task", and verdicts that do not wait ------------------
# ScriptedOutcomeEnv: a task of 0.1 m/s lands every episode at its first policy step, one of
# 0.2 m/s (like the unseen task) runs to the smoke preset's 20-step time limit. With 8
# evaluation episodes a task (2 rows of 4) and a target of 0.5, a task needs 7 landings.
SCRIPTED = ["--preset", "smoke", "--progress-seconds", "0", "--eval-episodes", "8",
            "--target-success", "0.5", "--num-timesteps", "900"]


def scripted_run(tmp_path, name, *tasks):
    from scripted_env import ScriptedOutcomeEnv
    from compile_cache import CACHE

    out = tmp_path / name
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(landing_env, "LandingEnv", ScriptedOutcomeEnv)
        rc = cli_main([*SCRIPTED, "--tasks", *map(str, tasks), "--out", str(out), "--compile-cache", CACHE])
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return rc, rows, json.loads((out / "summary.json").read_text())


def test_a_run_whose_other_task_never_lands_does_not_stop(tmp_path):
    """Task 0 passes within 4 policy steps; task 1 fails at its time limit (step 20, the
    second training step): the evaluation ends there, and the run goes on to its end."""
    rc, rows, summary = scripted_run(tmp_path, "half", 0.1, 0.0, 0.2, 0.0)
    assert rc == 0
    assert summary["target_reached"] is False and summary["steps"] == 900
    first = rows[0]
    assert first["eval/task0/verdict"] == 1 and first["eval/task1/verdict"] == -1
    assert first["eval/task0/landed"] == 1.0 and first["eval/task1/landed"] == 0.0
    assert first["eval/seen_at_step"] == 360 and first["eval/tasks_passed"] == 1
    assert [(r["step"], r["eval/seen_at_step"]) for r in rows] == [(0, 360), (360, 720)]  # and one in flight


def test_an_evaluation_ends_when_its_verdicts_are_certain_not_when_the_unseen_task_ends(tmp_path):
    """Both training tasks pass within the first training step (10 policy steps) while
    the unseen task's episodes run to step 20: the evaluation, and the run, end at once."""

    rc, rows, summary = scripted_run(tmp_path, "both", 0.1, 0.0, 0.12, 0.0)
    assert rc == 0
    assert summary["target_reached"] is True and summary["steps_to_target"] == 0
    assert summary["steps"] == 180 and summary["landings_needed"] == 7
    (row,) = rows
    assert row["eval/seen_at_step"] == 180 and row["eval/tasks_passed"] == 2
    assert row["eval/unseen/episodes"] == 0  # still running, not waited on


def test_every_activation_has_its_jax_and_numpy_function():
    from mjx_landing.policy.inference import ACTIVATIONS

    assert set(jax_policy.ACTIVATIONS) == set(inference._ACTIVATIONS) == set(ACTIVATIONS)
    x = np.linspace(-3, 3, 13, dtype=np.float32)
    for name in ACTIVATIONS:
        np.testing.assert_allclose(inference._ACTIVATIONS[name](x), np.asarray(jax_policy.ACTIVATIONS[name](x)),
                                   rtol=1e-6, atol=1e-6, err_msg=name)


# --- What the evaluation judges, and what it and a checkpoint cost --------------------------
def evaluation_domains(preset: str, rows: int = 60):
    """The randomisation the evaluation episodes of ``preset`` start with (rows episodes)."""


    _, _, judge = prepare.environments(PRESETS[preset])
    states = jax.jit(judge.reset)(jax.random.split(jax.random.PRNGKey(0), rows))
    return jax.tree.map(np.asarray, states.info["domain"])


def test_the_robust_preset_judges_under_its_training_conditions_the_default_under_nominal():
    import math

    robust, default = evaluation_domains("robust"), evaluation_domains("default")
    paper = np.array([3.0, math.pi / 8, math.pi / 2])
    np.testing.assert_allclose(default.start_pose, np.tile(paper, (60, 1)), rtol=1e-6)
    assert np.all(default.action_delay == 0) and np.all(default.mass_scale == 1.0)
    assert np.abs(robust.start_pose - paper).max(axis=0).min() > 0.1  # radius, elevation, azimuth all drawn
    assert robust.start_pose[:, 0].min() >= 1.5 and robust.start_pose[:, 0].max() <= 5.0
    assert np.any(robust.action_delay > 0) and robust.action_delay.max() <= 2
    assert robust.mass_scale.std() > 0 and np.any(robust.change_step < 2**31 - 1)
    assert PRESETS["robust"].eval_conditions == "training" and PRESETS["default"].eval_conditions == "nominal"


@pytest.mark.parametrize("preset", ["default", "robust"])
def test_the_presets_first_policy_descends_from_their_starts_whatever_the_seed(preset):
    """With Brax's draw a seed's first policy could climb from the start (seed 1's did, and
    rarely reached the target); the presets start every seed descending, the same in every
    start state: at the training's start observations, with the normaliser as at step 0."""
    cfg = PRESETS[preset]
    _, train_env, _ = prepare.environments(cfg)
    obs = jax.jit(train_env.reset)(jax.random.split(jax.random.PRNGKey(0), 64)).obs  # (64, O)
    nets = ppo.make_networks(train_env.observation_size, train_env.action_size, cfg.ppo)
    for seed in range(3):
        policy = ppo.init_policy(nets, jax.random.PRNGKey(seed), cfg.ppo.initial_action_std,
                                 cfg.ppo.initial_action_mean)
        loc, std = first_actions(nets, policy, obs)
        offsets = np.tanh(loc)  # (64, 3): x, y, z, fractions of the action limit
        assert np.all(offsets[:, 2] < -0.4) and np.abs(offsets[:, :2]).max() < 0.1
        np.testing.assert_allclose(std, 0.8, atol=0.05)


def test_staggered_starts_stagger_the_training_batch_not_the_evaluation():
    smoke = PRESETS["smoke"]
    for staggered in (False, True):
        cfg = dataclasses.replace(smoke, ppo=dataclasses.replace(smoke.ppo, staggered_starts=staggered))
        _, train_env, judge = prepare.environments(cfg)
        keys = jax.random.split(jax.random.PRNGKey(1), 32)
        steps = np.asarray(jax.jit(train_env.reset)(keys).info["steps"])
        assert (len(np.unique(steps)) > 1) == staggered and steps.max() < cfg.env.episode_length
        np.testing.assert_array_equal(np.asarray(jax.jit(judge.reset)(keys).info["steps"]), 0)


def test_at_the_default_size_evaluation_rows_and_a_checkpoint_are_small():
    """From the loop state's shapes at the default preset (8 192 envs): the evaluation's
    rows, one episode each (960: an evaluation lasts one episode; docs/performance.md,
    "The sweep"), are <= 11 % of the stepped batch, and one checkpoint holds <= 20 MB."""
    from mjx_landing.training import checkpoints


    s = prepare.setup(PRESETS["default"])
    template = prepare.template(s)
    stepped = template.env.obs.shape[1]  # (devices, N + E, 8)
    assert stepped == s.cfg.ppo.num_envs + s.num_eval_envs
    assert s.num_eval_envs / stepped <= 0.11, (s.num_eval_envs, stepped)
    assert s.num_eval_envs * PRESETS["default"].eval_episodes_per_row >= 10 * PRESETS["default"].eval_episodes
    size = checkpoints.nbytes(checkpoints.stored(template))
    assert size <= 20e6, size
    assert checkpoints.nbytes(template) > 10 * size  # the whole state: the MJX outputs dropped
