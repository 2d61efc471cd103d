"""Fig. 4 from run folders: the mean and std across seeds at their evaluation steps, the
plot written, and a missing run folder refused; a run's report.png drawn from its folder
(a committed one, and an older one) with that run's numbers in its panels."""

import dataclasses
import io
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from assertions import assert_one_error_line  # tests/ is on sys.path

from mjx_landing import runtime
from mjx_landing.cli import report as report_cli
from mjx_landing.task.config import shaping_discount_of
from mjx_landing.training import curves, report
from mjx_landing.training.config import PRESETS

ROOT = pathlib.Path(__file__).resolve().parent.parent
REPORTED_RUN = ROOT / "docs" / "runs" / "cpu_report_seed0"  # the README's report
OLD_RUN = ROOT / "docs" / "runs" / "h100_default_v3_seed0"  # metrics.jsonl of the earlier trainer


def _write_run(path, steps, rewards, landed):
    path.mkdir()
    lines = [
        json.dumps({"step": s, curves.REWARD_KEY: r, curves.SUCCESS_KEY: l})
        for s, r, l in zip(steps, rewards, landed)
    ]
    # a line without evaluation keys (as a progress record would be) must be skipped
    lines.insert(1, json.dumps({"step": 5, "elapsed_s": 1.0}))
    (path / "metrics.jsonl").write_text("\n".join(lines) + "\n")


def test_mean_std_on_the_evaluation_steps_up_to_the_shortest_run():
    a = (np.array([0.0, 10.0, 20.0]), np.array([0.0, 2.0, 4.0]))
    b = (np.array([0.0, 10.0]), np.array([2.0, 6.0]))
    grid, mean, std = curves.mean_std_on_grid([a, b])
    np.testing.assert_array_equal(grid, [0.0, 10.0])
    np.testing.assert_allclose(mean, [1.0, 4.0])
    np.testing.assert_allclose(std, [1.0, 2.0])


def test_mean_std_interpolates_runs_evaluated_at_other_steps():
    a = (np.array([0.0, 10.0]), np.array([0.0, 10.0]))
    b = (np.array([0.0, 4.0, 10.0]), np.array([0.0, 0.0, 6.0]))
    grid, mean, _ = curves.mean_std_on_grid([a, b])
    np.testing.assert_array_equal(grid, [0.0, 4.0, 10.0])
    np.testing.assert_allclose(mean, [0.0, 2.0, 8.0])  # a is 4.0 at step 4


def test_fig4_writes_a_png_from_three_runs(tmp_path):
    runs = []
    for seed in range(3):
        run = tmp_path / f"seed{seed}"
        _write_run(run, [0, 100, 200], [0.0, 30.0 + seed, 60.0], [0.0, 0.5 + 0.1 * seed, 1.0])
        runs.append(str(run))
    out = tmp_path / "fig" / "fig4.png"
    assert report_cli.fig4_main([*runs, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig4_draws_each_seed_to_its_own_end(tmp_path, monkeypatch):
    """Runs that stop at their target end at different steps: the mean stops at the shortest,
    each seed's own line goes on to its last evaluation."""
    ends = [200, 500]
    runs = []
    for seed, end in enumerate(ends):
        run = tmp_path / f"seed{seed}"
        _write_run(run, [0, 100, end], [0.0, 30.0, 60.0], [0.0, 0.5, 1.0])
        runs.append(run)
    drawn = {}

    def keep(fig, path, dpi):
        drawn["fig"] = fig
        return path

    monkeypatch.setattr(curves.files, "save_png", keep)
    curves.fig4(runs, tmp_path / "fig4.png")
    for ax in drawn["fig"].axes:
        line_ends = sorted(max(line.get_xdata()) * 1e6 for line in ax.get_lines())
        assert line_ends == pytest.approx([200, 200, 500])  # the mean, then the two seeds


def test_missing_metrics_is_a_one_line_error(tmp_path, capsys):
    assert report_cli.fig4_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no metrics.jsonl in") and err.count("\n") == 1
    assert not (tmp_path / "f.png").exists()


# --- report.png: a run at a glance ----------------------------------------------------------------
def _panels(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.get_label() in ("success", "reward", "endings", "wall")}


def _by_gid(artists):
    return {a.get_gid(): a for a in artists if a.get_gid()}


def test_the_report_of_a_committed_run_carries_its_numbers():
    run = report.read(REPORTED_RUN)
    assert run.summary is not None and run.config is not None
    last, summary = run.rows[-1], run.summary
    fig = report.figure(run)
    try:
        panels = _panels(fig)
        success = _by_gid(panels["success"].lines)
        tasks = run.config["env"]["tasks"]
        assert len(report.per_task_keys(run)) == len(tasks)
        for i in range(len(tasks)):  # the final success per task is the last metrics row's
            key = f"eval/task{i}/landed"
            assert success[key].get_ydata()[-1] == pytest.approx(100 * last[key])
            assert len(success[key].get_ydata()) == len(run.rows)
        assert success["eval/unseen/landed"].get_ydata()[-1] == pytest.approx(100 * last["eval/unseen/landed"])
        assert success["target"].get_ydata()[0] == pytest.approx(100 * run.config["target_success"])
        assert success["steps_to_target"].get_xdata()[0] == summary["steps_to_target"]  # (steps < 10 000)
        reward = _by_gid(panels["reward"].lines)
        for key in ("eval/episode_reward", "eval/episode_reward/dock", "eval/episode_reward/field",
                    "eval/episode_reward/shaping"):
            assert reward[key].get_ydata()[-1] == pytest.approx(last[key])
        landed = [p for p in panels["endings"].patches if p.get_gid() == "eval/episode_landed"]
        assert landed[-1].get_height() == pytest.approx(last["eval/episode_landed"] * last["eval/episodes"])
        wall = _by_gid(panels["wall"].patches)
        assert wall["compile_s"].get_width() == pytest.approx(summary["compile_s"])
        assert wall["train_s"].get_width() == pytest.approx(summary["train_s"] - summary["eval_s"])
        assert wall["eval_s"].get_width() == pytest.approx(summary["eval_s"])
        assert sum(p.get_width() for p in wall.values()) == pytest.approx(summary["wall_s"])
        if summary["time_to_target_s"] is not None:
            marked = _by_gid(panels["wall"].lines)["time_to_target_s"]
            assert marked.get_xdata()[0] == pytest.approx(summary["time_to_target_s"])
        heading = fig._suptitle.get_text()
        for fact in (summary["device"]["kind"], f"{summary['num_envs']} envs", f"seed {summary['seed']}",
                     report.preset_of(run.config)):
            assert fact in heading, heading
    finally:
        runtime.pyplot().close(fig)


def test_an_older_run_folder_reports_what_it_recorded(tmp_path):
    """docs/runs/h100_default_v3_seed0: no summary.json, no per-task success: the mean
    success is drawn, and the wall-time panel says why it has no breakdown."""
    run = report.read(OLD_RUN)
    assert run.summary is None
    fig = report.figure(run)
    try:
        panels = _panels(fig)
        mean = _by_gid(panels["success"].lines)[curves.SUCCESS_KEY]
        assert mean.get_ydata()[-1] == pytest.approx(100 * run.rows[-1][curves.SUCCESS_KEY])
        assert "no breakdown without summary.json" in " ".join(t.get_text() for t in panels["wall"].texts)
        assert _by_gid(panels["wall"].patches)["elapsed_s"].get_width() == pytest.approx(run.rows[-1]["elapsed_s"])
    finally:
        runtime.pyplot().close(fig)
    assert report_cli.main([str(OLD_RUN), "--out", str(tmp_path / "old.png")]) == 0
    assert (tmp_path / "old.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_preset_of_a_config_is_named_with_what_differs():
    cfg = PRESETS["smoke"]
    written = json.loads(json.dumps(dataclasses.asdict(
        dataclasses.replace(cfg, env=shaping_discount_of(cfg.env, cfg.ppo.discounting), seed=3, out="x"))))
    assert report.preset_of(written) == "preset smoke"
    written["env"]["task_jitter"] = [0.05, 0.39]
    assert report.preset_of(written) == "preset smoke + task_jitter"
    assert report.preset_of(None) == "preset ?"


def test_a_failed_report_is_a_warning_and_leaves_the_run_folder_alone(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    _write_run(run_dir, [0, 100], [0.0, 1.0], [0.0, 0.5])
    (run_dir / "summary.json").write_text('{"steps": 100}')

    def broken(run):
        raise RuntimeError("no fonts\non this machine")

    monkeypatch.setattr(report, "figure", broken)
    stream = io.StringIO()
    assert report.write_report(run_dir, stream) is None
    assert stream.getvalue() == "warning: report.png not written: no fonts on this machine\n"
    assert sorted(p.name for p in run_dir.iterdir()) == ["metrics.jsonl", "summary.json"]


@pytest.mark.parametrize("make, fragment", [
    (lambda d: None, "is not a folder"),
    (lambda d: d.mkdir(), "no metrics.jsonl in"),
    (lambda d: (d.mkdir(), (d / "metrics.jsonl").write_text("")), "holds no evaluation yet"),
], ids=["no folder", "no metrics", "no rows"])
def test_a_report_of_a_folder_without_metrics_is_a_one_line_error(make, fragment, tmp_path, capsys):
    make(tmp_path / "run")
    rc = report_cli.main([str(tmp_path / "run"), "--out", str(tmp_path / "r.png")])
    assert_one_error_line(rc, capsys.readouterr().err, fragment)
    assert not (tmp_path / "r.png").exists()


def test_a_report_that_cannot_be_written_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "file").write_text("a file, not a folder")
    rc = report_cli.main([str(OLD_RUN), "--out", str(tmp_path / "file" / "report.png")])
    assert_one_error_line(rc, capsys.readouterr().err, "--out: cannot write to")


def test_report_py_without_metrics_exits_2_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mjx_landing.cli.report", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert_one_error_line(proc.returncode, proc.stderr, "no metrics.jsonl in")
