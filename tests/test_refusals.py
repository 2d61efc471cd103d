"""Every setting finite and in range, every run in a folder of its own, every check before
the first write: the refusals of train and eval (one line, exit 2), the run folder's
guards, and files written whole with the mode asked for. Needs no compile."""

import dataclasses
import hashlib
import importlib.util
import json
import os
import pathlib
import stat

import pytest
from assertions import assert_one_error_line  # tests/ is on sys.path

from mjx_landing import files
from mjx_landing.cli import eval as eval_cli
from mjx_landing.cli import train as train_cli
from mjx_landing.task import env as landing_env
from mjx_landing.training import checkpoints, run_folder
from mjx_landing.training.config import PRESETS

NONFINITE_TRAIN = {
    "entropy cost nan": (["--entropy-cost", "nan"], "--entropy-cost must be a number >= 0, got nan"),
    "final learning rate negative": (["--learning-rate-final", "-1e-4"],
                                     "--learning-rate-final must be a number >= 0, got -0.0001"),
    "reward scaling inf": (["--reward-scaling", "inf"], "--reward-scaling must be a positive number, got inf"),
    "clipping nan": (["--clipping-epsilon", "nan"], "--clipping-epsilon must be a positive number, got nan"),
    "gae lambda above 1": (["--gae-lambda", "1.5"], "--gae-lambda must be in [0, 1], got 1.5"),
    "grad norm nan": (["--max-grad-norm", "nan"], "--max-grad-norm must be a positive number"),
    "initial action std 0": (["--initial-action-std", "0"],
                             "--initial-action-std must be a number in (0, 10] (or None), got 0.0"),
    "initial action std 100": (["--initial-action-std", "100"], "--initial-action-std must be a number in (0, 10]"),
    "initial action mean of 2 actions": (["--initial-action-mean", "0", "-0.5"],
                                         "--initial-action-mean must be 3 numbers in (-1, 1) (offset x, y, z), got 0.0 -0.5"),
    "initial action mean 1": (["--initial-action-mean", "0", "0", "1"], "--initial-action-mean must be 3 numbers in (-1, 1)"),
    "reward k nan": (["--reward-k", "nan"], "--reward-k must be a number in"),
    "r dock inf": (["--r-dock", "inf"], "--r-dock must be a positive number, got inf"),
    "shaping k negative": (["--shaping-k", "-1"], "--shaping-k must be a number in [0, inf]"),
    "start deviation nan": (["--start-deviation", "nan"], "--start-deviation must be a number in"),
    "shaping discount above 1": (["--shaping-discount", "2"], "--shaping-discount must be a number in [0, 1]"),
    "target nan": (["--target-success", "nan"], "--target-success must be a fraction in [0, 1]"),
    "target margin 1": (["--target-margin", "1"], "--target-margin must be a fraction in [0, 1), got 1.0"),
    "target 1 without a margin": (["--target-success", "1", "--target-margin", "0"],
                                  "--target-success 1 needs a --target-margin above 0"),
    "target margin too small to show": (["--target-success", "0.99", "--target-margin", "0", "--eval-episodes", "20"],
                                        "do not rule out 99 % success; give at least 299 episodes"),
    "seed 2**70": (["--seed", str(2**70)], "--seed must be an integer from 0 to 4294967295"),
    "negative seed": (["--seed", "-1"], "--seed must be an integer from 0 to"),
    "steps 2**70": (["--num-timesteps", str(2**70)], "--num-timesteps must be at most 2**53"),
    "envs 2**40": (["--num-envs", str(2**40)], "--num-envs must be at most"),
    "task beyond the UGV": (["--tasks", "1e30", "0"], "is beyond the UGV"),
    "turn rate beyond the UGV": (["--tasks", "0.1", "50"], "is beyond the UGV"),
    "task box beyond the UGV": (["--task-jitter", "0", "0", "--task-box", "0", "5", "-1", "1"], "is beyond the UGV"),
    "out empty": (["--out", ""], "--out '' names no folder"),
    "out here": (["--out", "."], "--out . is the current folder"),
}


@pytest.fixture
def no_build(monkeypatch):
    """Building an environment fails the test: every refusal comes before it."""
    def trip(*args, **kwargs):
        raise AssertionError("validation passed: the run went on to build the environment")
    monkeypatch.setattr(landing_env, "LandingEnv", trip)


@pytest.mark.parametrize("argv, fragment", NONFINITE_TRAIN.values(), ids=NONFINITE_TRAIN.keys())
def test_train_refuses_nonfinite_and_unbounded_settings(argv, fragment, tmp_path, monkeypatch, capsys, no_build):
    monkeypatch.chdir(tmp_path)
    extra = [] if "--out" in argv else ["--out", str(tmp_path / "run")]
    rc = train_cli.main(["--preset", "smoke", *argv, *extra, "--compile-cache", ""])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)
    assert not (tmp_path / "run").exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--tasks", "1e30,0"], "is beyond the UGV"),
    (["--tasks", "0.1,4"], "is beyond the UGV"),
    (["--grid", "0:3:2,-1:1:3"], "is beyond the UGV"),
    (["--seed", str(2**70)], "--seed must be an integer from 0 to 4294967295"),
], ids=["speed 1e30", "turn rate 4", "grid beyond", "seed 2**70"])
def test_eval_refuses_tasks_beyond_the_ugv_and_huge_seeds(argv, fragment, capsys, no_build):
    rc = eval_cli.main([*argv, "--episodes", "1"])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)


# --- The run folder ------------------------------------------------------------------------------
def test_fresh_names_differ_and_latest_points_at_the_newest(tmp_path):
    first = pathlib.Path(run_folder.fresh_name("smoke", 3, root=str(tmp_path)))
    assert first.name.startswith("smoke-s3-") and not first.exists()
    first.mkdir()
    second = pathlib.Path(run_folder.fresh_name("smoke", 3, root=str(tmp_path)))
    assert second != first  # the same second: a suffix, never the same folder
    second.mkdir()
    run_folder.point_latest(first)
    run_folder.point_latest(second)
    latest = tmp_path / "latest"
    assert latest.is_symlink() and latest.resolve() == second.resolve()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, second.name, "latest"])


def test_a_folder_with_files_is_refused_unless_overwrite_of_a_run(tmp_path):
    run = tmp_path / "run"
    assert run_folder.check_out(str(run), False, False) == run  # new: fine, and not created
    assert not run.exists()
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    with pytest.raises(run_folder.RunFolderError, match="already holds files"):
        run_folder.check_out(str(run), False, False)
    with pytest.raises(run_folder.RunFolderError, match="empties only run folders"):
        run_folder.check_out(str(run), False, True)
    (run / "config.json").write_text("{}")
    assert run_folder.check_out(str(run), False, True) == run
    assert run_folder.check_out(str(run), True, False) == run  # --resume continues there


def test_overwrite_empties_everything_but_the_held_lock(tmp_path):
    run = tmp_path / "run"
    for name in ("config.json", "metrics.jsonl", "tensorboard/events.out", "checkpoints/000000000180.npz",
                 ".lock", ".policy.npz.abc.tmp"):
        (run / name).parent.mkdir(parents=True, exist_ok=True)
        (run / name).write_text("old")
    run_folder.empty(run)
    assert [p.name for p in run.iterdir()] == [".lock"]


def test_a_stop_at_once_leaves_the_folder_as_it_was_or_empty(tmp_path):
    """A second signal, or one while the programs are built, ends the process at once: before
    the run claims its folder the lock file goes back to how it was (gone if the run made
    it); after, a fresh run's folder is emptied, lock and all."""
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    with run_folder.Lock(fresh) as lock:
        assert (fresh / run_folder.LOCK).read_text() == str(os.getpid())
        run_folder.abort_cleanup(fresh, lock, resume=False)()
        assert list(fresh.iterdir()) == []
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    (resumed / run_folder.LOCK).write_text("12345")  # a dead run's
    (resumed / run_folder.CONFIG).write_text("{}")
    with run_folder.Lock(resumed) as lock:
        run_folder.abort_cleanup(resumed, lock, resume=True)()
        assert (resumed / run_folder.LOCK).read_text() == "12345"
    assert sorted(p.name for p in resumed.iterdir()) == [run_folder.LOCK, run_folder.CONFIG]
    claimed = tmp_path / "claimed"
    claimed.mkdir()
    with run_folder.Lock(claimed) as lock:
        lock.claim()
        (claimed / run_folder.CONFIG).write_text("{}")
        run_folder.abort_cleanup(claimed, lock, resume=False)()
        assert list(claimed.iterdir()) == []


def test_a_killed_writers_temporaries_are_swept(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    stale = [tmp_path / ".policy.npz.x1.tmp", tmp_path / "checkpoints" / ".000000000180.npz.x2.tmp"]
    for p in stale:
        p.write_text("half")
    (tmp_path / "policy.npz").write_text("whole")
    assert sorted(run_folder.sweep_temporary(tmp_path)) == sorted(stale)
    assert not any(p.exists() for p in stale) and (tmp_path / "policy.npz").exists()


def _digest(folder: pathlib.Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def broken_run(tmp_path):
    """A smoke run's folder whose only checkpoint is truncated (as a kill mid-write on a
    file system without rename would leave it), with a stale lock of a dead process."""
    run = tmp_path / "run"
    cfg = dataclasses.replace(PRESETS["smoke"], out=str(run), compile_cache="")
    files.write_json(run / run_folder.CONFIG, dataclasses.asdict(cfg))
    (run / run_folder.CHECKPOINTS).mkdir()
    (run / run_folder.CHECKPOINTS / "000000000180.npz").write_bytes(b"PK\x03\x04 cut short")
    (run / run_folder.METRICS).write_text(json.dumps({"step": 0}) + "\n")
    (run / run_folder.LOCK).write_text("12345")
    return run


@pytest.mark.parametrize("extra", [[], ["--tasks", "0.1", "0"]], ids=["truncated checkpoint", "changed tasks"])
def test_a_refused_resume_leaves_the_folder_byte_identical(broken_run, extra, capsys):
    before = _digest(broken_run)
    rc = train_cli.main(["--resume", str(broken_run), *extra])
    assert_one_error_line(rc, capsys.readouterr().err, "no usable checkpoint")
    assert _digest(broken_run) == before
    rc = train_cli.main(["--resume", str(broken_run)])  # and a plain resume says the same again
    assert_one_error_line(rc, capsys.readouterr().err, "no usable checkpoint")
    assert _digest(broken_run) == before


# --- Files ---------------------------------------------------------------------------------------
def test_atomic_write_never_changes_the_umask_and_honours_it(tmp_path, monkeypatch):
    old = os.umask(0o027)
    try:
        monkeypatch.setattr(os, "umask", lambda *a: pytest.fail("os.umask is process-wide"))
        files.atomic_write(tmp_path / "a.bin", lambda f: f.write(b"x"))
    finally:
        monkeypatch.undo()
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.bin").stat().st_mode) == 0o640


def test_atomic_write_syncs_the_file_and_its_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(stat.S_IFMT(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    files.atomic_write(tmp_path / "a.bin", lambda f: f.write(b"x"))
    assert stat.S_IFREG in synced, "the file's data was not synced before the rename"
    assert stat.S_IFDIR in synced, "the folder (the rename) was not synced"
    assert synced.index(stat.S_IFREG) < synced.index(stat.S_IFDIR)


def test_atomic_write_never_writes_in_place(tmp_path):
    target = tmp_path / "policy.npz"
    target.write_bytes(b"old, whole")
    seen = []

    def write(f):
        f.write(b"new, part")
        seen.append(target.read_bytes())  # what a reader sees while the write runs
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        files.atomic_write(target, write)
    assert seen == [b"old, whole"] and target.read_bytes() == b"old, whole"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]  # no temporary left


# --- The checkpoint writer -----------------------------------------------------------------------
def test_close_raises_the_error_of_the_write_in_flight(tmp_path, monkeypatch):
    def broken_save(*args):
        raise ValueError("a leaf\nthat numpy cannot store")

    monkeypatch.setattr(checkpoints, "save", broken_save)
    writer = checkpoints.Writer(tmp_path)
    writer.submit(180, {}, {})
    with pytest.raises(run_folder.RunFolderError) as e:
        writer.close()
    assert "checkpoint of step 180 could not be written (ValueError: a leaf that numpy" in str(e.value)
    assert "\n" not in str(e.value)


def test_close_waits_for_the_write_in_flight(tmp_path, monkeypatch):
    import threading
    import time

    done = threading.Event()

    def slow_save(*args):
        time.sleep(0.5)
        done.set()

    monkeypatch.setattr(checkpoints, "save", slow_save)
    writer = checkpoints.Writer(tmp_path)
    writer.submit(180, {}, {})
    writer.close()
    assert done.is_set()


def test_close_stops_the_writer_thread(tmp_path, monkeypatch):
    import threading
    import time

    monkeypatch.setattr(checkpoints, "save", lambda *args: time.sleep(0.2))
    writer = checkpoints.Writer(tmp_path)
    writer.submit(180, {}, {})
    writer.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("checkpoint")]


# --- figures, report, bench: the same rule, before JAX -------------------------------------------
def _metrics(folder: pathlib.Path, text: str) -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metrics.jsonl").write_text(text)
    return folder


@pytest.mark.parametrize("text", ["", '{"step": 0, "eval/episode_rew', '{"step": "abc", "eval/episode_reward": 1}\n'],
                         ids=["empty", "half-written", "step not a number"])
def test_report_and_figures_refuse_metrics_without_an_evaluation(tmp_path, text, capsys):
    from mjx_landing.cli import report as report_cli

    run = _metrics(tmp_path / "run", text)
    assert_one_error_line(report_cli.main([str(run)]), capsys.readouterr().err, "holds no evaluation")
    assert_one_error_line(report_cli.fig4_main([str(run)]), capsys.readouterr().err, "holds no evaluation")
    assert sorted(p.name for p in run.iterdir()) == ["metrics.jsonl"]


def test_figures_refuse_a_folder_as_out_and_default_into_the_run(tmp_path, capsys, monkeypatch):
    from mjx_landing.cli import report as report_cli

    monkeypatch.chdir(tmp_path)
    row = {"step": 0, "eval/episode_reward": 1.0, "eval/episode_landed": 0.5}
    run = _metrics(tmp_path / "run", json.dumps(row) + "\n" + json.dumps({**row, "step": 360}) + "\n")
    assert_one_error_line(report_cli.fig4_main([str(run), "--out", str(tmp_path)]), capsys.readouterr().err,
                          "is a folder")
    assert report_cli.fig4_main([str(run)]) == 0
    assert (run / "fig4_reward.png").is_file() and not (tmp_path / "docs").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--eval-episodes", "0"], "--eval-episodes must be at least 1"),
    (["--seeds", str(2**70)], "--seed and --seeds must be integers from 0 to"),
    (["--out", "{tmp}"], "is a folder"),
    (["--profile", "/dev/null/trace"], "--profile: cannot write to /dev/null/trace"),
    pytest.param(["--figures", "raw-warp"], "pip install 'mjx_landing[warp]'", marks=pytest.mark.skipif(
        importlib.util.find_spec("warp") is not None, reason="warp-lang is installed here")),
], ids=["bad flag", "no episodes", "huge seed", "folder as out", "profile under a file", "warp figure without warp"])
def test_bench_refuses_bad_inputs_before_jax(argv, fragment, tmp_path, capsys):
    import subprocess
    import sys

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code = ("import sys\nfrom mjx_landing.cli import bench\nrc = bench.main(sys.argv[1:])\n"
            "assert 'jax' not in sys.modules, 'JAX imported before the inputs were checked'\nsys.exit(rc)")
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
    assert_one_error_line(done.returncode, done.stderr, fragment)
