"""The benchmark: it stops cleanly on Ctrl-C (the lines already printed stand, a one-line
notice replaces the traceback, exit status 130), and its time-to-target figure runs each
seed through train.py and reports the median; its Warp figure is set over the JAX one and
refused without warp-lang or on several devices; its raw figure holds the drone at hover
thrust; ``--profile`` writes a JAX profiler trace (no Python tracer) and marks the lines it
slowed."""

import importlib.util
import json
import os

import jax
import pytest
from assertions import assert_one_error_line  # tests/ is on sys.path

from mjx_landing.bench import sweep, throughput
from mjx_landing.cli import bench as bench_cli
from mjx_landing.training import run_folder


def test_interrupt_in_a_figure_keeps_earlier_lines_and_exits_130(monkeypatch, capsys):
    calls = []

    def fake_bench_train(base_cfg, num_envs, args, devices):
        calls.append(num_envs)
        if len(calls) == 2:
            raise KeyboardInterrupt  # what bench_train raises when a signal stopped its run
        return {"value": 500.0, "unit": "env steps/s", "devices": devices, "compile_s": 1.0,
                "compiling_calls": {"training_step": 1, "begin_evaluation": 1}}

    monkeypatch.setattr(sweep, "batch_sharding", lambda n: None)
    monkeypatch.setattr(sweep, "bench_train", fake_bench_train)
    assert bench_cli.main(["--figures", "train", "--num-envs", "8", "16", "32", "--eval-episodes", "8"]) == 130
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert [(r["figure"], r["num_envs"]) for r in rows] == [("train", 8), ("train_compile", 8)]
    assert calls == [8, 16]  # nothing runs after the interrupt
    last = err.strip().splitlines()[-1]
    assert last.startswith("[bench] interrupted:") and "--resume" not in err


def test_time_to_target_runs_each_seed_and_prints_the_median(capsys, tmp_path):
    """Two smoke runs through train.py with a target of 0 (reached at the first evaluation):
    a line per seed from its summary.json, then their median; --keep copies each run folder
    with train.py's log and without its checkpoints."""
    from smoke_runs import CACHE

    args = ["--figures", "time-to-target", "--seeds", "0", "1", "--compile-cache", CACHE,
            "--keep", str(tmp_path / "kept"),
            "--train-args", "--preset smoke --target-success 0 --progress-seconds 0"]
    assert bench_cli.main(args) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    seeds = [r for r in rows if r["figure"] == "time_to_target"]
    (median,) = [r for r in rows if r["figure"] == "time_to_target_median"]
    assert [r["seed"] for r in seeds] == [0, 1]
    assert all(r["target_reached"] and r["steps_to_target"] == 0 and r["value"] > 0 for r in seeds)
    assert median["value"] == (seeds[0]["value"] + seeds[1]["value"]) / 2 and median["reached"] == 2
    for seed in (0, 1):
        kept = tmp_path / "kept" / f"seed{seed}"
        assert {p.name for p in kept.iterdir()} == {
            run_folder.CONFIG, run_folder.METRICS, run_folder.POLICY, run_folder.SUMMARY, run_folder.REPORT,
            run_folder.TRAIN_LOG}
        assert "target" in (kept / run_folder.TRAIN_LOG).read_text()


def test_time_to_target_interrupted_keeps_the_seeds_it_finished(monkeypatch, capsys, tmp_path):
    """Ctrl-C while seed 1 trains: seed 0's line was printed (and appended to --out) when its
    run ended, no median follows, seed 2 never starts, exit status 130."""
    started = []

    class FakeTrainPy:  # subprocess.Popen as the benchmark uses it for train.py
        def __init__(self, cmd, **_):
            seed, out = int(cmd[cmd.index("--seed") + 1]), cmd[cmd.index("--out") + 1]
            started.append(seed)
            self.returncode = 0
            self.stdout = self.progress(seed, out)

        @staticmethod
        def progress(seed, out):
            yield f"seed {seed} training\n"
            if seed == 1:
                raise KeyboardInterrupt  # the Ctrl-C, while the benchmark reads the run's output
            os.makedirs(out)
            summary = {"target_reached": True, "time_to_target_s": 42.0, "num_envs": 64, "seed": seed,
                       "device": {"count": 1}}
            with open(os.path.join(out, run_folder.SUMMARY), "w") as f:
                json.dump(summary, f)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(sweep, "_git_commit", lambda: None)  # the only other subprocess
    monkeypatch.setattr(throughput.subprocess, "Popen", FakeTrainPy)
    lines = tmp_path / "ttt.jsonl"
    assert bench_cli.main(["--figures", "time-to-target", "--seeds", "0", "1", "2", "--out", str(lines)]) == 130
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert [(r["figure"], r["seed"], r["value"]) for r in rows] == [("time_to_target", 0, 42.0)]
    assert [json.loads(line)["seed"] for line in lines.read_text().splitlines()] == [0]
    assert started == [0, 1]
    assert err.strip().splitlines()[-1].startswith("[bench] interrupted:")


def _warp_installed(monkeypatch) -> None:
    """As if ``warp-lang`` were installed (CI has not got it: its wheel is 149 MB)."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "warp" else real(name, *a))


def test_warp_figure_is_set_over_the_raw_one_at_the_same_batch(monkeypatch, capsys):
    """``--figures raw raw-warp``: each back-end's line, then warp_over_raw (bench_raw is
    replaced: the plumbing, not the speed, is under test)."""
    rates = {"jax": 1000.0, "warp": 2500.0}
    monkeypatch.setattr(sweep, "bench_raw", lambda env_cfg, n, steps, scan, sharding, impl: {
        "value": rates[impl], "unit": "physics steps/s", "impl": impl})
    _warp_installed(monkeypatch)
    assert bench_cli.main(["--figures", "raw", "raw-warp", "--num-envs", "8", "--devices", "1"]) == 0
    rows = {r["figure"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    assert rows["raw"]["impl"] == "jax" and rows["raw-warp"]["impl"] == "warp"
    assert rows["warp_over_raw"]["value"] == pytest.approx(2.5)


def test_warp_figure_refuses_several_devices(monkeypatch, capsys):
    import jax

    _warp_installed(monkeypatch)
    monkeypatch.setattr(jax, "local_device_count", lambda: 2)
    rc = bench_cli.main(["--figures", "raw-warp", "--num-envs", "8", "--devices", "1", "2"])
    assert_one_error_line(rc, capsys.readouterr().err, "the raw-warp figure runs on one device: add --devices 1")


def test_raw_figure_holds_the_drone_at_hover_thrust():
    """The raw figure's scene at m g / 4 a rotor: after 20 physics steps (0.4 s) the drone is
    where it started, within a millimetre, and every state is finite."""
    from mjx_landing.sim import scene
    from mjx_landing.training.config import PRESETS

    env_cfg = PRESETS["default"].training_env
    mj_model = scene.load_model(env_cfg.physics_dt)
    start = float(mj_model.qpos0[scene.scene_ids(mj_model).drone_qpos + 2])
    res = throughput.bench_raw(env_cfg, 4, 1, 20, throughput.batch_sharding(1))
    assert res["impl"] == "jax" and res["state_finite"] and res["physics_steps_per_call"] == 20
    assert abs(res["drone_height_m"] - start) < 1e-3, (res["drone_height_m"], start)


def test_profile_writes_a_trace_and_marks_the_figures_it_slowed(tmp_path, capsys):
    trace_dir = tmp_path / "trace"
    rc = bench_cli.main(["--figures", "raw", "--num-envs", "4", "--steps", "1", "--scan-length", "2",
                         "--devices", "1", "--profile", str(trace_dir)])
    assert rc == 0
    out, err = capsys.readouterr()
    (row,) = map(json.loads, out.splitlines())
    assert row["figure"] == "raw" and row["profiler_trace"] == str(trace_dir)
    (xplane,) = trace_dir.glob("plugins/profile/*/*.xplane.pb")
    host = jax.profiler.ProfileData.from_file(str(xplane)).find_plane_with_name("/host:CPU")
    names = [event.name for line in host.lines for event in line.events]
    assert any("raw" in name or "jit" in name for name in names), names[:20]  # XLA's runs are there
    assert not [n for n in names if n.startswith("$")], "the Python tracer is on"  # its events are '$file:line name'
    assert f"profiler trace in {trace_dir}/plugins/profile/" in err
