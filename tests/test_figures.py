"""Fig. 4 from run folders: the mean and std across seeds at their evaluation steps, the
plot written, and a missing run folder refused."""

import json

import numpy as np

from mjx_landing import figures


def _write_run(path, steps, rewards, landed):
    path.mkdir()
    lines = [
        json.dumps({"step": s, figures.REWARD_KEY: r, figures.SUCCESS_KEY: l})
        for s, r, l in zip(steps, rewards, landed)
    ]
    # a line without evaluation keys (as a progress record would be) must be skipped
    lines.insert(1, json.dumps({"step": 5, "elapsed_s": 1.0}))
    (path / "metrics.jsonl").write_text("\n".join(lines) + "\n")


def test_mean_std_on_the_evaluation_steps_up_to_the_shortest_run():
    a = (np.array([0.0, 10.0, 20.0]), np.array([0.0, 2.0, 4.0]))
    b = (np.array([0.0, 10.0]), np.array([2.0, 6.0]))
    grid, mean, std = figures.mean_std_on_grid([a, b])
    np.testing.assert_array_equal(grid, [0.0, 10.0])
    np.testing.assert_allclose(mean, [1.0, 4.0])
    np.testing.assert_allclose(std, [1.0, 2.0])


def test_mean_std_interpolates_runs_evaluated_at_other_steps():
    a = (np.array([0.0, 10.0]), np.array([0.0, 10.0]))
    b = (np.array([0.0, 4.0, 10.0]), np.array([0.0, 0.0, 6.0]))
    grid, mean, _ = figures.mean_std_on_grid([a, b])
    np.testing.assert_array_equal(grid, [0.0, 4.0, 10.0])
    np.testing.assert_allclose(mean, [0.0, 2.0, 8.0])  # a is 4.0 at step 4


def test_fig4_writes_a_png_from_three_runs(tmp_path):
    runs = []
    for seed in range(3):
        run = tmp_path / f"seed{seed}"
        _write_run(run, [0, 100, 200], [0.0, 30.0 + seed, 60.0], [0.0, 0.5 + 0.1 * seed, 1.0])
        runs.append(str(run))
    out = tmp_path / "fig" / "fig4.png"
    assert figures.main([*runs, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_missing_metrics_is_a_one_line_error(tmp_path, capsys):
    assert figures.main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no metrics.jsonl in") and err.count("\n") == 1
    assert not (tmp_path / "f.png").exists()
