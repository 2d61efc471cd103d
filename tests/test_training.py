"""Training end to end, the npz export against Brax's inference, and the JAX shim."""

import json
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

from mjx_landing import compat, evaluation, export, inference
from mjx_landing.config import PRESETS
from mjx_landing.training import network_factory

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


def test_shim_adds_device_put_replicated(monkeypatch):
    monkeypatch.delattr(jax, "device_put_replicated", raising=False)
    assert compat.install() is True
    tree = {"a": jnp.arange(3.0), "b": jnp.ones((2, 2))}
    out = jax.device_put_replicated(tree, jax.local_devices())
    n = len(jax.local_devices())
    assert out["a"].shape == (n, 3) and out["b"].shape == (n, 2, 2)
    np.testing.assert_array_equal(np.asarray(out["a"])[0], np.arange(3.0))
    assert set(out["a"].sharding.device_set) == set(jax.local_devices())
    assert compat.install() is False  # present now: left alone


def test_cpu_lapack_warning_only_for_large_cpu_batches_on_jax_0_10():
    big = compat.LAPACK_SAFE_BATCH + 1
    text = compat.cpu_lapack_warning(big, "cpu", "0.10.2")
    assert text.startswith("warning: ") and "\n" not in text and "0.11.2" in text
    assert compat.cpu_lapack_warning(compat.LAPACK_SAFE_BATCH, "cpu", "0.10.2") is None
    assert compat.cpu_lapack_warning(big, "gpu", "0.10.2") is None
    assert compat.cpu_lapack_warning(big, "cpu", "0.11.2") is None
    assert compat.cpu_lapack_warning(big, "cpu", "0.9.2") is None


def test_npz_actions_equal_brax_inference(tmp_path):
    cfg = PRESETS["default"]
    nets = network_factory(cfg)(8, 3, preprocess_observations_fn=running_statistics.normalize)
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
    assert inference.FORMAT == export.FORMAT

    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (1000, 8)) * 2.0)
    with jax.default_matmul_precision("highest"):
        expected = np.asarray(brax_policy(jnp.asarray(obs), jax.random.PRNGKey(0))[0])
        from_jax = np.asarray(evaluation.jax_policy(loaded)(jnp.asarray(obs)))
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
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) >= 2
    last = json.loads(lines[-1])
    assert last["step"] >= 2000 and "eval/episode_landed" in last
    assert policy.metadata["env_steps"] == last["step"]
    assert json.loads((out / "config.json").read_text())["ppo"]["num_envs"] == 18


def test_eval_prints_the_table_and_writes_json(smoke_run, tmp_path):
    out, _ = smoke_run
    js = tmp_path / "eval.json"
    proc = run_script("eval.py", "--policy", str(out / "policy.npz"), "--episodes", "2",
                      "--json", str(js))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "success" in proc.stdout and "(0.25, +0.500)" in proc.stdout
    rows = json.loads(js.read_text())["tasks"]
    assert len(rows) == 10 and rows[-1]["task"] == [0.25, 0.5]
    for r in rows:
        total = r["success_pct"] + r["collided_pct"] + r["out_of_bounds_pct"] + r["timed_out_pct"]
        assert total == pytest.approx(100.0 - r["nonfinite_pct"])


def test_eval_summary_counts_a_landing_once():
    """A drone started 3 cm over the parked pad and pushed down lands within a second."""
    import math

    from mjx_landing.config import EnvConfig
    from mjx_landing.env import LandingEnv

    env = LandingEnv(EnvConfig(episode_length=12, start_radius=0.03, start_elevation=math.pi / 2,
                               start_deviation=0.0, tasks=((0.0, 0.0),)))
    down = lambda obs: jnp.array([0.0, 0.0, -1.0])
    tasks = jnp.zeros((2, 2))
    _, records, _ = jax.jit(lambda t, k: evaluation.rollout(env, down, t, k))(
        tasks, jax.random.split(jax.random.PRNGKey(0), 2)
    )
    (row,) = evaluation.summarise([(0.0, 0.0)], jax.tree.map(np.asarray, records), episodes=2)
    assert row["success_pct"] == 100.0
    assert 0.4 <= row["time_to_land_s"] <= 1.2  # t_land = 0.4 s plus the short descent
    assert row["touchdown_offset_m"] < 0.05
