"""What a new user sees from the command lines: no run that can hang (jax 0.10's CPU LAPACK
hazard refused before anything compiles, naming the command that works), compile lines with
seconds, no library notice or traceback, and the Python API's plain results."""

import dataclasses
import os
import re
import subprocess
import sys
import time
import typing

import jax
import pytest

import mjx_landing
from mjx_landing import runtime
from mjx_landing.cli import api
from mjx_landing.cli import bench as bench_cli
from mjx_landing.cli import train as train_cli
from mjx_landing.policy import inference
from mjx_landing.sim import scene
from mjx_landing.training import validation
from mjx_landing.training.config import PRESETS, Activation, ConfigError, num_eval_envs

ON_JAX_0_10_CPU = jax.default_backend() == "cpu" and jax.__version__.startswith("0.10.")
PROMPT_S = 30
"""A refusal's bound: about 4 s alone on a 2-core CPU (importing JAX and MJX), more beside
the suite's other worker."""
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu"}
SCRIPTS = os.path.dirname(sys.executable)


def script(name, *args, timeout=60):
    """A console script of this environment, its time taken: (CompletedProcess, seconds)."""
    t = time.monotonic()
    proc = subprocess.run([os.path.join(SCRIPTS, name), *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=os.getcwd())
    return proc, time.monotonic() - t


def test_lapack_refusal_starts_past_the_safe_batch_on_jax_0_10_cpus_only():
    safe = runtime.LAPACK_SAFE_BATCH
    text = runtime.cpu_lapack_refusal(safe + 1, "cpu", "CMD", "0.10.2")
    assert "\n" not in text and f"{safe + 1} environments" in text and "run CMD" in text
    assert runtime.cpu_lapack_refusal(safe, "cpu", "CMD", "0.10.2") is None
    for backend, version in (("gpu", "0.10.2"), ("cpu", "0.11.2"), ("cpu", "0.9.2")):
        assert runtime.cpu_lapack_refusal(100 * safe, backend, "CMD", version) is None
    assert runtime.cpu_lapack_chunk(336, "cpu", "0.10.2") == 112  # 3 even chunks under 146
    assert runtime.cpu_lapack_chunk(safe, "cpu", "0.10.2") is None


def test_the_safe_batch_is_the_largest_jax_0_10_never_splits_for_this_scene():
    """jax 0.10 splits a batch of Cholesky factorisations of the scene's nv x nv matrices
    (nv^3 / 3 FLOP each) once it holds 200 000 FLOP: one more degree of freedom in the MJCF
    would lower the safe batch, and this fails until LAPACK_SAFE_BATCH follows."""
    nv = scene.load_model().nv
    safe = runtime.LAPACK_SAFE_BATCH
    assert runtime.largest_unsplit_batch(nv) == safe
    assert safe * (nv**3 // 3) < 200_000 <= (safe + 1) * (nv**3 // 3)


def test_the_training_command_a_refusal_names_is_valid_and_within_the_safe_batch():
    cfg = train_cli.parse_train_args(validation.CPU_SAFE_FLAGS.split())
    validation.check(cfg, 1, 1, "cpu")  # the default preset's stop rule accepts its episodes
    assert cfg.ppo.num_envs + num_eval_envs(cfg) <= runtime.LAPACK_SAFE_BATCH
    doubled = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, num_envs=2 * cfg.ppo.num_envs))
    if ON_JAX_0_10_CPU:
        validation.refuse_lapack_hazard(cfg, 1, 1, "cpu")
        with pytest.raises(ConfigError, match="would deadlock"):
            validation.refuse_lapack_hazard(doubled, 1, 1, "cpu")


@pytest.mark.skipif(not ON_JAX_0_10_CPU, reason="the hazard exists on jax 0.10's CPU backend only")
def test_default_training_on_a_jax_0_10_cpu_stops_at_once_naming_what_runs(tmp_path):
    proc, seconds = script("mjx-landing-train", "--out", str(tmp_path / "run"))
    assert proc.returncode == 2 and seconds < PROMPT_S, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ")
    assert f"mjx-landing-train {validation.CPU_SAFE_FLAGS}" in proc.stderr
    assert not (tmp_path / "run").exists()  # refused before the run folder was made


@pytest.mark.skipif(not ON_JAX_0_10_CPU, reason="the hazard exists on jax 0.10's CPU backend only")
def test_default_bench_on_a_jax_0_10_cpu_stops_at_once_with_a_clean_stdout():
    proc, seconds = script("mjx-landing-bench")
    assert proc.returncode == 2 and seconds < PROMPT_S, proc.stderr
    assert proc.stdout == ""  # JSON lines only: no "Failed to import warp"
    assert proc.stderr.count("\n") == 1 and f"mjx-landing-bench {bench_cli.CPU_SAFE_FLAGS}" in proc.stderr
    assert bench_cli.lapack_refusal(bench_cli.parse_args(bench_cli.CPU_SAFE_FLAGS.split())) is None
    assert bench_cli.lapack_refusal(bench_cli.parse_args(["--num-envs", "146", "--figures", "env"])) is None
    assert bench_cli.lapack_refusal(bench_cli.parse_args(["--num-envs", "147", "--figures", "env"]))


def test_help_names_the_console_scripts_and_lists_choices():
    train_help, _ = script("mjx-landing-train", "--help")
    eval_help, _ = script("mjx-landing-eval", "--help")
    assert train_help.stdout.startswith("usage: mjx-landing-train")
    assert eval_help.stdout.startswith("usage: mjx-landing-eval")
    assert "--activation {relu,tanh,swish}" in train_help.stdout
    assert "--tensorboard, --no-tensorboard" in train_help.stdout
    assert typing.get_args(Activation) == inference.ACTIVATIONS  # the choices and the numpy functions agree
    for text in (train_help.stdout, eval_help.stdout):
        assert not re.search(r"issue \d", text, re.IGNORECASE)
        for module in re.findall(r"(?<![/\w])mjx_landing(?:[./][a-z_]+)+", text):
            path = module.replace(".", "/").removesuffix("/py")
            assert os.path.exists(path + ".py") or os.path.isdir(path), module


def test_import_mjx_landing_and_load_policy_need_numpy_only():
    code = ("import sys; from mjx_landing import load_policy; p = load_policy('landing'); "
            "import numpy as np; print(p.offset(np.zeros(8, np.float32)).shape, "
            "sorted(m for m in ('jax', 'mujoco', 'brax', 'flax') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV,
                          cwd="/", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "(3,) []"


@pytest.mark.xdist_group("smoke_run")
def test_smoke_training_prints_its_compile_lines_and_no_notice(killed_run):
    text = "\n".join(line for line, _ in killed_run["lines"])
    assert "compiling the training program" in text
    assert re.search(r"compiled: the first training step ended \d+\.\d s after the start", text)
    assert "Failed to import" not in text and "Traceback" not in text


def test_eval_notes_episodes_shorter_than_the_default_presets():
    from mjx_landing.evaluation.config import EvalConfig
    from mjx_landing.evaluation.evaluate import episode_length_note
    from mjx_landing.task.config import EnvConfig
    from mjx_landing.task.env import LandingEnv

    note = episode_length_note(EvalConfig(), LandingEnv(EnvConfig(episode_length=20)))
    assert note.startswith("note: evaluating with the 20-step (4 s) episodes") and "--episode-length 400" in note
    assert episode_length_note(EvalConfig(), LandingEnv(EnvConfig())) is None
    assert episode_length_note(EvalConfig(episode_length=20), LandingEnv(EnvConfig(episode_length=20))) is None


def test_the_api_sets_each_field_where_it_lives_and_names_an_unknown_one():
    cfg = api._replaced(PRESETS["smoke"], {"seed": 3, "num_envs": 4, "episode_length": 7})
    assert (cfg.seed, cfg.ppo.num_envs, cfg.env.episode_length) == (3, 4, 7)
    with pytest.raises(TypeError, match="unknown field 'bogus'"):  # after a top-level field too
        mjx_landing.train(preset="smoke", seed=3, bogus=1)
