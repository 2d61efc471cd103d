"""The paper's Fig. 4 from run folders: deterministic evaluation reward and success against
env steps, mean +- std over seeds up to the shortest run, and each seed's own curve to its
end: runs that stop at their target end at different steps (``mjx-landing-figures RUN_DIR ...``)."""

import pathlib

import numpy as np

from mjx_landing import files, runtime
from mjx_landing.training import run_folder

REWARD_KEY = "eval/episode_reward"
SUCCESS_KEY = "eval/episode_landed"


class CurveError(ValueError):
    """A run folder Fig. 4 cannot be drawn from; the message is one line."""


def read_curve(run_dir: pathlib.Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``key`` from a run's metrics.jsonl; CurveError where no row holds
    a finite number under it."""
    path = pathlib.Path(run_dir) / run_folder.METRICS
    try:
        rows = run_folder.read_metrics(path)
    except (OSError, UnicodeDecodeError) as e:
        raise CurveError(f"cannot read {path}: {getattr(e, 'strerror', None) or e}") from None
    rows = sorted((r for r in rows if isinstance(r.get(key), (int, float)) and np.isfinite(r[key])),
                  key=lambda r: r["step"])
    if not rows:
        raise CurveError(f"{path} holds no evaluation with {key} yet")
    return np.array([r["step"] for r in rows], dtype=float), np.array([r[key] for r in rows])


def mean_std_on_grid(curves):
    """Mean and std of (steps, values) curves at every step any of them was evaluated, up to
    the shortest run's last step (curves are linearly interpolated in between): grid, mean, std.

    Runs of one preset evaluate at the same steps, so there the grid is exactly those steps.
    """
    end = min(c[0][-1] for c in curves)
    grid = np.unique(np.concatenate([s[s <= end] for s, _ in curves]))
    stacked = np.stack([np.interp(grid, s, v) for s, v in curves])
    return grid, stacked.mean(0), stacked.std(0)


def fig4(run_dirs, out: pathlib.Path) -> pathlib.Path:
    plt = runtime.pyplot()
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 3.8))
    panels = ((ax_r, REWARD_KEY, "episode reward", None), (ax_s, SUCCESS_KEY, "success rate", (0.0, 1.0)))
    for ax, key, label, bounds in panels:
        curves = [read_curve(pathlib.Path(d), key) for d in run_dirs]
        grid, mean, std = mean_std_on_grid(curves)
        low, high = mean - std, mean + std
        if bounds is not None:
            low, high = np.clip(low, *bounds), np.clip(high, *bounds)
        ax.plot(grid / 1e6, mean, "o-", color="tab:blue", markersize=4,
                label=f"mean of {len(curves)} seed{'s, to the shortest run' if len(curves) > 1 else ''}")
        ax.fill_between(grid / 1e6, low, high, color="tab:blue", alpha=0.25, label="+- std")
        for i, (steps, values) in enumerate(curves):
            ax.plot(steps / 1e6, values, "-", color="0.45", linewidth=0.8, alpha=0.8,
                    label="each seed, to its end" if i == 0 else None)
        ax.set_xlabel("env steps (millions)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax_s.legend(loc="lower right", fontsize=8)
    ax_r.set_title("Fig. 4: accumulated reward per episode (deterministic eval)", fontsize=9)
    ax_s.set_title("landing success over all 9 training tasks", fontsize=9)
    fig.tight_layout()
    return files.save_png(fig, out, dpi=130)
