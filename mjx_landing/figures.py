"""The paper's Fig. 4 from run folders: episode reward against env steps, mean +- std.

    python -m mjx_landing.figures runs/seed0 runs/seed1 runs/seed2 --out docs/fig4_reward.png

Fig. 5 (top-view trajectories) comes from ``eval.py --plots``.
"""

import argparse
import json
import pathlib
import sys

import numpy as np

REWARD_KEY = "eval/episode_reward"
SUCCESS_KEY = "eval/episode_landed"


def read_curve(run_dir: pathlib.Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``key`` from a run's metrics.jsonl."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]
    rows = [r for r in rows if key in r]
    return np.array([r["step"] for r in rows], dtype=float), np.array([r[key] for r in rows])


def mean_std_on_grid(curves, points: int = 50):
    """Interpolates each (steps, values) curve onto a shared step grid: grid, mean, std."""
    end = min(c[0][-1] for c in curves)
    grid = np.linspace(0.0, end, points)
    stacked = np.stack([np.interp(grid, s, v) for s, v in curves])
    return grid, stacked.mean(0), stacked.std(0)


def fig4(run_dirs, out: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((ax_r, REWARD_KEY, "episode reward"), (ax_s, SUCCESS_KEY, "success rate")):
        curves = [read_curve(pathlib.Path(d), key) for d in run_dirs]
        grid, mean, std = mean_std_on_grid(curves)
        ax.plot(grid / 1e6, mean, color="tab:blue", label=f"mean of {len(curves)} seed{'s' if len(curves) > 1 else ''}")
        ax.fill_between(grid / 1e6, mean - std, mean + std, color="tab:blue", alpha=0.25, label="+- std")
        ax.set_xlabel("env steps (millions)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax_r.legend(loc="lower right", fontsize=8)
    ax_r.set_title("Fig. 4: accumulated reward per episode (deterministic eval)", fontsize=9)
    ax_s.set_title("landing success over all 9 training tasks", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders holding metrics.jsonl")
    parser.add_argument("--out", default="docs/fig4_reward.png", help="PNG to write")
    args = parser.parse_args(argv)
    missing = [r for r in args.runs if not (pathlib.Path(r) / "metrics.jsonl").is_file()]
    if missing:
        print(f"error: no metrics.jsonl in {', '.join(missing)}", file=sys.stderr)
        return 2
    print(f"wrote {fig4(args.runs, pathlib.Path(args.out))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
