"""report.png: a training run at a glance, drawn from its metrics.jsonl and summary.json alone.

One figure: success per training task and on the unseen task against env steps (the target
line, the step that reached it, the task that lagged), the evaluation episodes' reward and
its named terms, how those episodes ended, and where the wall time went (compile, training,
evaluation, checkpoints) with the time to target marked; titled with the preset, device,
batch and seed. Training writes it into the run folder as the run ends (``write_report``);
for a run in progress, or an older folder:

    mjx-landing-report RUN_DIR [--out PATH]

What a folder does not record is said on the figure, never filled in: an older run has no
per-task success or summary.json, a run in progress no summary.json yet.
"""

import dataclasses
import json
import pathlib
import sys

import numpy as np

from mjx_landing import constants as C
from mjx_landing import files, runtime
from mjx_landing.task import endings
from mjx_landing.training import curves, run_folder
from mjx_landing.training.config import PRESETS

WALL_PARTS = (("compile_s", "compile", "tab:purple"), ("train_s", "training", "tab:blue"),
              ("eval_s", "evaluation", "tab:cyan"), ("checkpoint_s", "checkpoints", "tab:olive"))
"""summary.json's seconds, in the order the bar shows them (its label, its colour)."""
DPI = 110  # 1540 x 990 pixels
COMPARED = ("env", "ppo", "target_success", "target_margin", "target_confirmations", "eval_episodes")
"""The config.json sections that make a preset (the rest says where and how a run ran)."""


class ReportError(Exception):
    """The folder holds nothing to report; the message is one line for the user."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What a run folder tells: its metrics rows and, where present, summary and config."""

    folder: pathlib.Path
    rows: list  # metrics.jsonl, one dict per evaluation, by step
    summary: dict | None  # summary.json; None: absent, unreadable or older than the rows
    config: dict | None  # config.json; None: absent or unreadable
    notes: tuple  # what the folder lacks, said on the figure


def _read_json(path: pathlib.Path, notes: list) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        notes.append(f"{path.name} unreadable ({e.__class__.__name__})")
        return None
    return data if isinstance(data, dict) else None


def read(run_dir) -> RunRecord:
    """The run in ``run_dir``; ReportError where it has no metrics.jsonl with a row in it."""
    folder = pathlib.Path(run_dir).expanduser()
    metrics = folder / run_folder.METRICS
    if not folder.is_dir():
        raise ReportError(f"{folder} is not a folder")
    if not metrics.is_file():
        raise ReportError(f"no {run_folder.METRICS} in {folder}: not a run folder, or its first evaluation "
                          "has not finished")
    try:
        rows = run_folder.read_metrics(metrics)
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"cannot read {metrics}: {getattr(e, 'strerror', None) or e}") from None
    if not rows:
        raise ReportError(f"{metrics} holds no evaluation yet")
    rows = sorted(rows, key=lambda r: r["step"])
    notes = []
    summary = _read_json(folder / run_folder.SUMMARY, notes)
    if summary is None and not notes:
        notes.append("no summary.json: a run in progress, or one from before summaries")
    elif summary is not None and (summary.get("steps") or 0) < rows[-1]["step"]:
        notes.append(f"summary.json is older than the metrics (step {summary.get('steps') or 0:,}): "
                     "a resumed run in progress")
        summary = None
    return RunRecord(folder, rows, summary, _read_json(folder / run_folder.CONFIG, notes), tuple(notes))


# --- What the title says ------------------------------------------------------------------------
def _leaves(tree, prefix=""):
    """{"a.b": leaf} of nested dicts (lists are leaves)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out = {}
    for k, v in tree.items():
        out.update(_leaves(v, f"{prefix}.{k}" if prefix else k))
    return out


def preset_of(config: dict | None) -> str:
    """The preset a config.json was trained with: its name, or the closest with what differs."""
    if config is None:
        return "preset ?"
    ran = _leaves({k: config.get(k) for k in COMPARED if k in config})
    best = None
    for name, preset in PRESETS.items():
        preset = dataclasses.replace(preset, env=preset.training_env)
        as_json = json.loads(json.dumps(dataclasses.asdict(preset)))
        wanted = _leaves({k: as_json[k] for k in COMPARED})
        differ = sorted(k for k in set(ran) | set(wanted) if ran.get(k) != wanted.get(k))
        if best is None or len(differ) < len(best[1]):
            best = (name, differ)
    name, differ = best
    if not differ:
        return f"preset {name}"
    if len(differ) <= 3:
        return f"preset {name} + {', '.join(k.split('.')[-1] for k in differ)}"
    return f"own settings ({len(differ)} differ from the nearest preset, {name})"


def title(run: RunRecord) -> str:
    s, c = run.summary or {}, run.config or {}
    device = s.get("device")
    device = (f"{device.get('count', '?')} x {device.get('kind', '?')}" if isinstance(device, dict)
              else "device not recorded")
    ppo = c.get("ppo", {})
    envs = s.get("num_envs", ppo.get("num_envs", "?"))
    batch = (f" (minibatch {ppo['batch_size']} x {ppo['num_minibatches']})"
             if "batch_size" in ppo and "num_minibatches" in ppo else "")
    seed = s.get("seed", c.get("seed", "?"))
    return f"{run.folder.name}: {preset_of(run.config)}, {device}, {envs} envs{batch}, seed {seed}"


def target_of(run: RunRecord) -> float | None:
    for source in (run.summary, run.config):
        if source and source.get("target_success") is not None:
            return float(source["target_success"])
    return None


def task_label(run: RunRecord, i: int) -> str:
    tasks = (run.config or {}).get("env", {}).get("tasks")
    if tasks and i < len(tasks):
        return f"task {i} ({tasks[i][0]:g}, {tasks[i][1]:+.2f})"
    return f"task {i}"


# --- The panels ---------------------------------------------------------------------------------
def _step_scale(run: RunRecord) -> tuple[float, str]:
    """The unit of the env-step axis (1, 1e3 or 1e6) and its label."""
    last = run.rows[-1]["step"]
    for unit, word in ((1e6, "millions"), (1e3, "thousands")):
        if last >= 10 * unit:
            return unit, f"env steps of the evaluated policy ({word})"
    return 1.0, "env steps of the evaluated policy"


def _series(run: RunRecord, key: str) -> np.ndarray | None:
    """``key`` of every row (NaN where a row lacks it); None where no row has it."""
    if not any(key in r for r in run.rows):
        return None
    return np.array([r.get(key, np.nan) for r in run.rows], dtype=float)


def per_task_keys(run: RunRecord) -> list[str]:
    last, keys = run.rows[-1], []
    while f"eval/task{len(keys)}/landed" in last:
        keys.append(f"eval/task{len(keys)}/landed")
    return keys


def draw_success(ax, run: RunRecord, x, xlabel, unit: float) -> None:
    keys = per_task_keys(run)
    last = run.rows[-1]
    worst = min(keys, key=lambda k: last[k]) if keys else None
    lags = worst is not None and last[worst] < max(last[k] for k in keys)  # else none lags
    for i, key in enumerate(keys):
        lagging = lags and key == worst
        ax.plot(x, 100 * _series(run, key), "o-", ms=3, lw=2.2 if lagging else 1.0,
                label=task_label(run, i) + (" (lags)" if lagging else ""), gid=key)
    mean = _series(run, curves.SUCCESS_KEY)
    if mean is not None:
        ax.plot(x, 100 * mean, "k-", lw=2.5, alpha=0.35 if keys else 1.0, gid=curves.SUCCESS_KEY,
                label="mean over training tasks")
    unseen = _series(run, "eval/unseen/landed")
    if unseen is not None:
        ax.plot(x, 100 * unseen, "s--", color="black", ms=3, lw=1.2, gid="eval/unseen/landed",
                label=f"unseen ({C.UNSEEN_TASK[0]:g}, {C.UNSEEN_TASK[1]:+.2f})")
    target = target_of(run)
    if target is not None:
        ax.axhline(100 * target, color="red", ls=":", lw=1.2, label=f"target {100 * target:g} %", gid="target")
    reached = (run.summary or {}).get("steps_to_target")
    if reached is not None:
        ax.axvline(reached / unit, color="red", lw=1, alpha=0.6, gid="steps_to_target",
                   label=f"target reached: step {reached:,}")
    what = ("per-task success not recorded (an older run): mean only" if not keys else
            f"last: worst {task_label(run, keys.index(worst))} {100 * last[worst]:.0f} %")
    ax.set_title(f"landing success per task, deterministic evaluation\n{what}", fontsize=9)
    ax.set_ylim(-3, 103)
    ax.set_ylabel("success %")
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best")


def draw_reward(ax, run: RunRecord, x, xlabel) -> None:
    total = _series(run, curves.REWARD_KEY)
    if total is not None:
        ax.plot(x, total, "o-", color="black", lw=2, ms=3, label="episode reward", gid=curves.REWARD_KEY)
    prefix = curves.REWARD_KEY + "/"
    terms = sorted({k for r in run.rows for k in r if k.startswith(prefix) and not k.endswith("_std")})
    for key in terms:
        ax.plot(x, _series(run, key), "-", lw=1.2, label=key[len(prefix):], gid=key)
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_title("episode reward of the training tasks and its terms (mean per episode)", fontsize=9)
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def draw_endings(ax, run: RunRecord, x, xlabel) -> None:
    episodes = _series(run, "eval/episodes")
    scale = episodes if episodes is not None else 100.0
    shares = [(e, _series(run, f"eval/episode_{e.name}")) for e in endings.ENDINGS]
    shares = [(e, np.nan_to_num(v) * scale) for e, v in shares if v is not None]
    apart = np.diff(np.unique(x))  # a confirming evaluation shares its policy's step
    width = 0.8 * (np.min(apart) if apart.size else 1.0)
    bottom = np.zeros(len(x))
    for e, counts in shares:
        ax.bar(x, counts, width, bottom=bottom, color=e.colour, label=e.name.replace("_", " "),
               gid=f"eval/episode_{e.name}")
        bottom += counts
    if episodes is not None:
        ax.set_ylabel(f"evaluation episodes (of {episodes[-1]:.0f})")
    else:
        ax.set_ylabel("% of evaluation episodes (counts not recorded)")
    ax.set_title("how the training tasks' evaluation episodes ended", fontsize=9)
    ax.set_xlabel(xlabel)
    ax.legend(fontsize=7, loc="lower right", framealpha=0.9)


def wall_parts(summary: dict) -> tuple[list, list[str]]:
    """[(key, label, seconds, colour)] of the wall-time bar from summary.json, training
    without its evaluation share, and the rest of the wall time as "other"; and notes on
    what summary.json lacks."""
    parts, notes = [], []
    seen = {key: summary.get(key) for key, _, _ in WALL_PARTS}
    for key, label, colour in WALL_PARTS:
        seconds = seen[key]
        if seconds is None:
            notes.append(f"summary.json has no {key}: {label} not shown apart")
            continue
        if key == "train_s" and seen["eval_s"] is not None:
            seconds -= seen["eval_s"]  # eval_s is the evaluation's share of train_s
        parts.append((key, label, float(seconds), colour))
    wall = summary.get("wall_s")
    if wall is not None:
        other = float(wall) - sum(s for _, _, s, _ in parts)
        if other > 0:
            parts.append(("other_s", "set-up and the rest", other, "lightgrey"))
    else:
        notes.append("summary.json has no wall_s")
    return parts, notes


def draw_wall(ax, run: RunRecord) -> None:
    s = run.summary
    notes = []
    if s is None:
        elapsed = float(run.rows[-1].get("elapsed_s", np.nan))
        parts = [("elapsed_s", "elapsed at the last evaluation", elapsed, "lightgrey")]
        parts = parts if np.isfinite(elapsed) else []
        notes.append("no breakdown without summary.json")
    else:
        parts, notes = wall_parts(s)
    left = 0.0
    for key, label, seconds, colour in parts:
        ax.barh([0], [seconds], left=left, color=colour, edgecolor="white", label=f"{label}: {seconds:,.1f} s",
                gid=key)
        left += seconds
    if s is not None and s.get("time_to_target_s") is not None:
        t = float(s["time_to_target_s"])
        ax.axvline(t, color="red", lw=2, gid="time_to_target_s")
        ax.annotate(f"target reached {t:,.1f} s", (t, 0.45), color="red", fontsize=8, ha="center")
    elif s is not None:
        notes.append("target not reached" if s.get("target_success") is not None else "no target set")
    if s is not None and s.get("stopped_by"):
        notes.append(f"stopped by {s['stopped_by']} before its step budget")
    if s is not None and s.get("resumed"):
        notes.append("resumed: the seconds of its last process")
    if s is not None and s.get("eval_s_note"):
        notes.append("evaluation rides inside the training batch: its share of the training steps")
    ax.set_yticks([])
    ax.set_ylim(-0.6, 0.8)
    ax.set_xlabel("wall time, s (from the process's start)")
    wall = f" ({s['wall_s']:,.0f} s in all)" if s and s.get("wall_s") is not None else ""
    ax.set_title(f"where the wall time went{wall}", fontsize=9)
    if parts:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3, frameon=False)
    if notes:
        ax.text(0.0, 0.98, "\n".join(notes), transform=ax.transAxes, fontsize=7, va="top", color="dimgrey")


def figure(run: RunRecord):
    """The report of ``run`` as a matplotlib figure (not saved)."""
    plt = runtime.pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(14, 9), gridspec_kw={"height_ratios": (1.25, 1)})
    (ax_success, ax_reward), (ax_endings, ax_wall) = axes
    unit, xlabel = _step_scale(run)
    x = np.array([r["step"] for r in run.rows], dtype=float) / unit  # (evaluations,)
    for ax, label in ((ax_success, "success"), (ax_reward, "reward"), (ax_endings, "endings"), (ax_wall, "wall")):
        ax.set_label(label)
    draw_success(ax_success, run, x, xlabel, unit)
    draw_reward(ax_reward, run, x, xlabel)
    draw_endings(ax_endings, run, x, xlabel)
    draw_wall(ax_wall, run)
    last = run.rows[-1]
    line = f"last evaluation: the policy of step {last['step']:,}"
    if curves.SUCCESS_KEY in last:
        line += f", success {100 * last[curves.SUCCESS_KEY]:.1f} % over the training tasks"
    if "eval/unseen/landed" in last:
        line += f", unseen task {100 * last['eval/unseen/landed']:.1f} %"
    notes = [n for n in run.notes if not n.startswith("no summary.json")]
    fig.suptitle(title(run) + "\n" + line + ("\n" + "; ".join(notes) if notes else ""), fontsize=11)
    fig.tight_layout()
    return fig


def write(run_dir, out=None) -> pathlib.Path:
    """Draws the report of the run in ``run_dir`` into ``out`` (default RUN_DIR/report.png)."""
    run = read(run_dir)
    return files.save_png(figure(run), pathlib.Path(out) if out else run.folder / run_folder.REPORT, dpi=DPI)


def write_report(run_dir, stream=sys.stderr) -> pathlib.Path | None:
    """``write`` for a run that just ended: a failure is one warning line on ``stream``, never
    an error, so the run's other files stand whatever happens here."""
    try:
        return write(run_dir)
    except Exception as e:  # noqa: BLE001 -- a figure must not fail a finished run
        print(f"warning: {run_folder.REPORT} not written: {' '.join(str(e).split()) or type(e).__name__}",
              file=stream, flush=True)
        return None
