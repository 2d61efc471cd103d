"""The evaluation's plots, each PNG written atomically: Fig. 5 (top-view trajectories,
``eval.py --plots``), the success heatmap over a task grid (``eval.py --grid``) and a
suite's summary (``eval.py --suite``). (Figures of training runs: ``training.curves``,
``training.report``.)
"""

import math
import pathlib

import numpy as np

from mjx_landing import constants as C
from mjx_landing import files, runtime


def plot_trajectories(path: pathlib.Path, tasks, drone0, records, episodes: int, dt: float) -> list[pathlib.Path]:
    """Top-view trajectories (paper Fig. 5): the first episode of each task, one panel each."""
    plt = runtime.pyplot()
    n = len(tasks)
    rows = math.ceil(n / 5)
    cols = math.ceil(n / rows)  # at most 5 a row, rows filled evenly (6 panels: 2 x 3)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for i, (v, w) in enumerate(tasks):
        ax = axes[i // cols][i % cols]
        b = i * episodes
        act = records["active"][:, b]
        steps = int(act.sum())
        drone = np.concatenate([drone0[b][None], records["drone"][:steps, b]])
        ugv = records["ugv"][:steps, b]
        ax.plot(ugv[:, 0], ugv[:, 1], "-", color="tab:red", lw=1, label="UGV")
        ax.plot(ugv[::15, 0], ugv[::15, 1], "o", color="tab:red", ms=4, mfc="none")
        ax.plot(drone[:, 0], drone[:, 1], "-", color="tab:blue", lw=1, label="drone")
        ax.plot(drone[::5, 0], drone[::5, 1], "o", color="tab:blue", ms=3, mfc="none")
        landed = records["landed"][:, b].sum() > 0
        travelled = float(np.sum(np.linalg.norm(np.diff(ugv[:, :2], axis=0), axis=1))) if steps > 1 else 0.0
        ax.set_title(f"v={v:.2f} m/s, w={w:+.2f} rad/s\n"
                     f"{'landed' if landed else 'not landed'} after {steps * dt:.1f} s, "
                     f"UGV moved {travelled:.2f} m", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle("Top view: UGV (red, marked every 15 policy steps), drone (blue, every 5)")
    fig.tight_layout()
    return [files.save_png(fig, path / "trajectories.png", dpi=120)]


def draw_success_grid(fig, ax, speeds, turn_rates, success, training_box, training_tasks,
                      unseen_task, title: str) -> None:
    """Success heatmap over (turn rate, speed) into ``ax``: success (n_speeds, n_turn_rates)
    in %, the training range dashed (``training_box`` ((v0, v1), (w0, w1)); None: the box
    around ``training_tasks``), the training tasks and the unseen task marked."""
    import matplotlib

    success = np.asarray(success, dtype=float)

    def edges(x):
        x = np.asarray(x, dtype=float)
        if len(x) == 1:
            half = 0.25 * abs(x[0]) or 0.05
            return np.array([x[0] - half, x[0] + half])
        mid = (x[1:] + x[:-1]) / 2
        return np.concatenate([[2 * x[0] - mid[0]], mid, [2 * x[-1] - mid[-1]]])

    mesh = ax.pcolormesh(edges(turn_rates), edges(speeds), success, vmin=0, vmax=100, cmap="viridis")
    for i, v in enumerate(speeds):
        for j, w in enumerate(turn_rates):
            ax.text(w, v, f"{success[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if success[i, j] < 60 else "black")
    tv = [t[0] for t in training_tasks]
    tw = [t[1] for t in training_tasks]
    (v0, v1), (w0, w1) = training_box if training_box is not None else ((min(tv), max(tv)), (min(tw), max(tw)))
    ax.add_patch(matplotlib.patches.Rectangle((w0, v0), w1 - w0, v1 - v0, fill=False, ec="red", lw=1.5,
                                              ls="--", label="training range"))
    if training_box is None:
        ax.plot(tw, tv, "r+", ms=6, label="training tasks")
    ax.plot([unseen_task[1]], [unseen_task[0]], "rx", ms=6, label="unseen task")
    ax.set_xlabel("UGV turn rate ω (rad/s)")
    ax.set_ylabel("UGV speed v (m/s)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(mesh, ax=ax, label="success %")


def plot_grid(path: pathlib.Path, speeds, turn_rates, success, training_tasks, unseen_task,
              title: str) -> pathlib.Path:
    """Success heatmap over (turn rate, speed): success (n_speeds, n_turn_rates) in %."""
    plt = runtime.pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 2.5 + 0.6 * len(turn_rates)), max(4.5, 2.0 + 0.45 * len(speeds))))
    draw_success_grid(fig, ax, speeds, turn_rates, success, None, training_tasks, unseen_task, title)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return files.save_png(fig, path, dpi=120)


def plot_suite(path: pathlib.Path, suite_name: str, results: list[dict], episodes: int,
                 training_box, training_tasks) -> pathlib.Path:
    """Mean and worst success per condition (bars), beside the task grid's heatmap."""
    plt = runtime.pyplot()
    grid = next((r for r in results if "grid" in r), None)
    fig, axes = plt.subplots(1, 2 if grid else 1, figsize=(14 if grid else 7, 0.35 * len(results) + 2.5),
                             squeeze=False)
    ax = axes[0][0]
    y = np.arange(len(results))[::-1]
    mean = [r["summary"]["success_mean_pct"] for r in results]
    worst = [r["summary"]["success_worst_pct"] for r in results]
    ax.barh(y + 0.2, mean, height=0.4, color="tab:blue", label="mean over tasks")
    ax.barh(y - 0.2, worst, height=0.4, color="tab:orange", label="worst task")
    ax.set_yticks(y, [r["name"] for r in results])
    ax.set_xlim(0, 100)
    ax.set_xlabel("landing success %")
    ax.axvline(80, color="grey", ls=":", lw=1)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    ax.set_title(f"suite {suite_name}: {episodes} episode(s) per task", fontsize=9)
    if grid:
        g = grid["grid"]
        draw_success_grid(fig, axes[0][1], g["speeds_mps"], g["turn_rates_radps"], g["success_pct"],
                            training_box, training_tasks, C.UNSEEN_TASK,
                            f"task-grid: success, {episodes} episode(s) per cell")
        axes[0][1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, frameon=False)
    fig.tight_layout()
    return files.save_png(fig, path, dpi=120)
