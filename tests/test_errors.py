"""Nothing cryptic: bad input ends in one line on stderr and exit status 2, with no
traceback and nothing compiled. (Ctrl-C and kill -9 during training: test_robustness.py.)

Bad command lines are checked in-process through ``cli.train_main`` / ``cli.eval_main``
(the functions train.py and eval.py exit with), with the environment and the rollout
replaced by tripwires: validation must fail before anything is built or compiled. A few
subprocesses check what only a real process shows: exit status, stderr, signals.
"""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from assertions import assert_one_error_line  # tests/ is on sys.path

from mjx_landing import constants as C
from mjx_landing.cli import eval as eval_cli
from mjx_landing.cli import parse
from mjx_landing.cli import train as train_cli
from mjx_landing.evaluation import evaluate, inputs, rollout
from mjx_landing.policy import export, inference
from mjx_landing.task import env as landing_env

ROOT = pathlib.Path(__file__).resolve().parent.parent


class Tripwire(Exception):
    pass


def _trip(*args, **kwargs):
    raise Tripwire("validation passed: the run went on to build the environment / compile")


# --- Bad command lines, in-process ----------------------------------------------------------
@pytest.fixture
def no_build(monkeypatch):
    """Building the environment or rolling out a policy fails the test."""
    monkeypatch.setattr(landing_env, "LandingEnv", _trip)
    for module in (evaluate, rollout):
        for name in ("LandingEnv", "rollout", "make_rollout_fn"):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, _trip)


def _not_a_folder(tmp_path):
    (tmp_path / "file").write_text("a file, not a folder")
    return str(tmp_path / "file" / "run")


TRAIN_CASES = {
    "zero envs": (["--num-envs", "0"], "--num-envs must be positive, got 0"),
    "negative envs": (["--num-envs", "-5"], "--num-envs must be positive, got -5"),
    "not a number": (["--num-envs", "abc"], "--num-envs: invalid value 'abc' (expected INT)"),
    "no value": (["--seed"], "--seed expects a value"),
    "float for int": (["--eval-episodes", "2.5"], "--eval-episodes: invalid value '2.5'"),
    "batch does not divide envs": (["--num-envs", "16", "--batch-size", "7", "--num-minibatches", "1"],
                                   "must be a multiple of --num-envs 16"),
    "more devices than visible": (["--devices", "99"], "--devices 99 asked for, but only"),
    "unknown preset": (["--preset", "fast"], "unknown --preset 'fast'; choose from default, paper, smoke"),
    "preset without a name": (["--preset"], "--preset expects a value"),
    "unknown flag": (["--num-env", "8"], "unrecognized argument(s): --num-env 8"),
    "bad bool": (["--normalize-observations", "maybe"], "unrecognized argument(s): maybe"),
    "odd task list": (["--tasks", "0.1", "0.2", "0.3"], "malformed task '0.3' in --tasks"),
    "task not numbers": (["--tasks", "0.1,0;fast,slow"], "malformed task 'fast,slow' in --tasks"),
    "task beyond the UGV": (["--tasks", "0.1,0;2,0"], "--tasks: task (2 m/s, 0 rad/s) is beyond the UGV"),
    "no tasks": (["--tasks"], "--tasks holds no task"),
    "negative task jitter": (["--task-jitter", "0.05", "-0.1"], "--task-jitter must be two numbers >= 0"),
    "bad dt": (["--physics-dt", "0.03"], "--physics-dt 0.03 must divide --control-dt 0.02"),
    "zero hidden": (["--hidden-sizes", "0", "8"], "--hidden-sizes must be positive"),
    "bad activation": (["--activation", "gelu"], "--activation: invalid choice 'gelu'; choose from relu, tanh, swish"),
    "unknown preset lists robust": (["--preset", "tough"], "choose from default, paper, smoke, robust"),
    "inverted range": (["--mass-scale", "1.2", "0.8"], "--mass-scale 1.2 0.8: the range's low end is above"),
    "negative delay": (["--action-delay", "-1", "2"], "--action-delay -1 2: must be >= 0"),
    "fractional delay": (["--action-delay", "0", "1.5"], "--action-delay: invalid value '0 1.5'"),
    "zero thrust": (["--thrust-scale", "0", "1"], "--thrust-scale 0.0 1.0: must be positive"),
    "air scale, effect off": (["--no-ground-effect", "--ground-effect-scale", "0.5", "1.5"],
                              "--ground-effect-scale scales an effect that is off: give --ground-effect too"),
    "zero motor tau": (["--motor-tau", "0"], "--motor-tau must be a positive number, got 0.0"),
    "box with jitter": (["--task-box", "0", "0.4", "-1", "1"], "--task-box and --task-jitter exclude each other"),
    "probability above 1": (["--command-change-prob", "1.5"], "--command-change-prob must lie within [0, 1]"),
    "negative paper-start share": (["--paper-start-prob", "-0.1"],
                                   "--paper-start-prob must lie within [0, 1], got -0.1"),
}


@pytest.mark.parametrize("argv, fragment", TRAIN_CASES.values(), ids=TRAIN_CASES.keys())
def test_bad_train_command_line(argv, fragment, tmp_path, capsys, no_build):
    rc = train_cli.main([*argv, "--out", str(tmp_path / "run"), "--compile-cache", ""])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)


def test_train_takes_tasks_as_eval_does_and_keeps_its_default_exact():
    eval_form = "0.1,0;0.2,0.5;0.3,-0.785"
    expected = ((0.1, 0.0), (0.2, 0.5), (0.3, -0.785))
    for argv in (["--tasks", eval_form], [f"--tasks={eval_form}"], ["--tasks", "0.1,0", "0.2,0.5", "0.3,-0.785"],
                 ["--tasks", "0.1", "0", "0.2", "0.5", "0.3", "-0.785"]):
        assert train_cli.parse_train_args(argv).env.tasks == expected, argv
    assert tuple(inputs.parse_tasks(eval_form)) == expected
    # The help shows the default rounded; the parsed default is the constant itself.
    assert train_cli.parse_train_args([]).env.tasks == C.TRAINING_TASKS


def test_output_folder_that_cannot_be_written(tmp_path, capsys, no_build):
    rc = train_cli.main(["--preset", "smoke", "--out", _not_a_folder(tmp_path), "--compile-cache", ""])
    assert_one_error_line(rc, capsys.readouterr().err, "cannot write to output folder")


def test_help_prints_everything_and_exits_0(capsys):
    with pytest.raises(SystemExit) as exit_:
        train_cli.main(["--preset", "smoke", "--help"])
    assert exit_.value.code in (0, None)
    out = capsys.readouterr().out
    for flag in ("--preset", "--num-envs", "--batch-size", "--episode-length", "--out", "--seed"):
        assert flag in out
    assert "(now: smoke)" in out


@pytest.fixture(scope="module")
def policy_files(tmp_path_factory):
    """A valid policy.npz and broken variants of it."""
    d = tmp_path_factory.mktemp("policies")

    class Normaliser:
        def __init__(self, n):
            self.mean, self.std = np.zeros(n), np.ones(n)

    def write(path, obs_size):
        rng = np.random.default_rng(0)
        sizes = [obs_size, 8, 6]
        layers = {f"hidden_{i}": {"kernel": rng.normal(size=(a, b)), "bias": np.zeros(b)}
                  for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:]))}
        meta = {"activation": "relu", "action_size": 3, "action_limit": 0.2}
        export.save_policy(path, Normaliser(obs_size), {"params": layers}, meta)

    write(d / "good.npz", 8)
    write(d / "obs9.npz", 9)
    raw = (d / "good.npz").read_bytes()
    (d / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    (d / "text.npz").write_text("not an archive\n")
    np.save(d / "array.npy", np.zeros(8))
    np.savez(d / "foreign.npz", weights=np.zeros(3))
    return d


EVAL_CASES = {
    "missing": (["--policy", "{d}/nope.npz"], "policy file not found"),
    "truncated": (["--policy", "{d}/truncated.npz"], "is not a readable npz policy file (truncated"),
    "not an npz": (["--policy", "{d}/text.npz"], "is not a readable npz policy file"),
    "a bare npy": (["--policy", "{d}/array.npy"], "a single .npy array"),
    "another npz": (["--policy", "{d}/foreign.npz"], "missing entry 'metadata'"),
    "other observation size": (["--policy", "{d}/obs9.npz"], "policy takes 9 observations, the environment gives 8"),
    "task without turn rate": (["--tasks", "0.1"], "malformed task '0.1' in --tasks"),
    "task not numbers": (["--tasks", "0.1,0;fast,slow"], "malformed task 'fast,slow'"),
    "task with three numbers": (["--tasks", "0.1,0,3"], "malformed task '0.1,0,3'"),
    "task not finite": (["--tasks", "nan,0"], "is not finite"),
    "no task": (["--tasks", ";"], "--tasks holds no task"),
    "zero episodes": (["--episodes", "0"], "--episodes must be positive"),
    "episodes not a number": (["--episodes", "many"], "--episodes: invalid value 'many'"),
    "unknown flag": (["--polcy", "x.npz"], "unrecognized argument(s): --polcy x.npz"),
    "unknown suite": (["--suite", "windy"], "unknown --suite 'windy'; choose from robust, robust-ci"),
    "unknown condition": (["--suite", "robust", "--conditions", "nominal,gusts"],
                          "unknown --conditions name 'gusts'; choose from nominal, wide-start"),
    "conditions without a suite": (["--conditions", "nominal"], "--conditions selects conditions of a --suite"),
    "suite with a delay": (["--suite", "robust-ci", "--action-delay", "1"], "--action-delay does not combine with --suite"),
    "suite with a start range": (["--suite", "robust", "--start-radius", "2:4"], "--start-radius does not combine"),
    "negative motor tau": (["--motor-tau", "-0.01"], "--motor-tau must be a time constant > 0 s, got -0.01"),
    "suite with ground effect": (["--suite", "robust-ci", "--ground-effect"],
                                 "--ground-effect does not combine with --suite"),
    "still air with drag": (["--still-air", "--drag"], "--still-air turns the air off"),
    "suite in still air": (["--suite", "robust-ci", "--still-air"], "--still-air does not combine with --suite"),
}


@pytest.mark.parametrize("argv, fragment", EVAL_CASES.values(), ids=EVAL_CASES.keys())
def test_bad_eval_command_line(argv, fragment, policy_files, capsys, no_build):
    argv = [a.format(d=policy_files) for a in argv]
    if "--policy" not in argv:
        argv += ["--policy", str(policy_files / "good.npz")]
    rc = eval_cli.main(argv)
    assert_one_error_line(rc, capsys.readouterr().err, fragment)


def test_eval_json_that_cannot_be_written(policy_files, tmp_path, capsys, no_build):
    rc = eval_cli.main(["--policy", str(policy_files / "good.npz"), "--json",
                        str(pathlib.Path(_not_a_folder(tmp_path)) / "eval.json")])
    assert_one_error_line(rc, capsys.readouterr().err, "--json: cannot write to")


@pytest.mark.parametrize("argv, fragment", [
    (["--video-fps", "30"], "--video-fps 30 must divide the control rate 50 Hz: one of 50, 25, 10, 5, 2, 1"),
    (["--video-fps", "0"], "--video-fps 0 must divide the control rate 50 Hz"),
    (["--video", "{bad}/landing.mp4"], "--video: cannot write to"),
    (["--video", "{tmp}"], "is a folder"),
], ids=["not a divisor", "zero", "unwritable folder", "a folder"])
def test_bad_video_flags(argv, fragment, policy_files, tmp_path, capsys, monkeypatch, no_build):
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))  # cli would set it for MuJoCo
    argv = [a.format(bad=_not_a_folder(tmp_path), tmp=tmp_path) for a in argv]
    if "--video" not in argv:
        argv += ["--video", str(tmp_path / "landing.mp4")]
    rc = eval_cli.main(["--policy", str(policy_files / "good.npz"), *argv])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)


def test_a_good_policy_file_loads(policy_files):
    assert inference.load_policy(policy_files / "good.npz", expected_observation_size=8).action(np.zeros(8)).shape == (3,)


# --- The same as real processes -------------------------------------------------------------
def run_script(*args, env=None, timeout=300):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_train_py_type_error_is_one_line_status_2():
    proc = run_script("train.py", "--num-envs", "abc")
    assert_one_error_line(proc.returncode, proc.stderr, "--num-envs: invalid value 'abc'")


def test_train_py_help_exits_0():
    proc = run_script("train.py", "--help")
    assert proc.returncode == 0, proc.stderr
    assert "--num-envs" in proc.stdout and "--preset" in proc.stdout and not proc.stderr.strip()
    assert "Failed to import warp" not in proc.stdout


def test_envs_that_two_devices_cannot_split(tmp_path):
    flags = "--xla_force_host_platform_device_count=2"
    proc = run_script("train.py", "--preset", "smoke", "--num-envs", "9", "--batch-size", "9",
                      "--num-minibatches", "2", "--out", str(tmp_path / "run"),
                      env={"XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"})
    assert_one_error_line(proc.returncode, proc.stderr, "--num-envs 9 does not divide evenly over 2 devices")
    assert not (tmp_path / "run").exists()  # failed before touching the output folder


def test_eval_py_truncated_policy_is_one_line_status_2(policy_files):
    proc = run_script("eval.py", "--policy", str(policy_files / "truncated.npz"))
    assert_one_error_line(proc.returncode, proc.stderr, "is not a readable npz policy file")


def test_the_tyro_hook_the_one_line_errors_rely_on_is_there():
    """cli words tyro's parse errors through tyro's private ``_errors`` module (its hook and
    event classes); a tyro without them would fall back to worse messages: fail here."""
    assert parse.tyro_errors() is not None, "tyro's _errors module lacks on_parse_error or " + ", ".join(parse.TYRO_EVENTS)
