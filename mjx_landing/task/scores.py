"""How evaluation episodes are scored, per task: the trainer's in-batch evaluation (from
its per-task sums) and ``eval.py``'s (from its rollout's per-step records).

Both count an episode by how it ended (``endings.ENDINGS``) and report success per task;
the training tasks come first, the unseen task last.
"""

import numpy as np

from mjx_landing.task import endings


def evaluation_scores(totals: dict, num_training_tasks: int) -> dict:
    """Flat ``eval/...`` metrics of a finished evaluation from its per-task sums.

    ``totals``: name -> (K,) sums over the ended episodes of each task, "episodes" their
    count; tasks 0..K-2 are the training tasks, K-1 the unseen one. ``eval/episode_<name>``
    are means over the training tasks' episodes (Brax's names), ``eval/task<i>/landed``
    each training task's success over its ``eval/task<i>/episodes`` ended episodes,
    ``eval/worst_task_landed`` the lowest of those among the tasks that ended an episode (a
    task none of whose episodes has ended has no success yet, not 0 %), and
    ``eval/unseen/<name>`` the unseen task's rates over the ``eval/unseen/episodes`` it
    ended (an evaluation over early, once every training task's verdict is certain, may
    have ended few or none of them).
    """
    t = num_training_tasks
    totals = {k: np.asarray(v, dtype=np.float64) for k, v in totals.items()}
    episodes = totals.pop("episodes")  # (K,)
    per_task = lambda name: totals[name] / np.maximum(episodes, 1)  # (K,)
    count = max(episodes[:t].sum(), 1)
    row = {}
    for name, v in totals.items():
        row[f"eval/episode_{'reward' if name == 'sum_reward' else name}"] = v[:t].sum() / count
    landed = per_task("landed")
    row["eval/episodes"] = episodes[:t].sum()
    row["eval/avg_episode_length"] = totals["length"][:t].sum() / count
    row["eval/time_to_land_s"] = totals["time_to_land"][:t].sum() / max(totals["landed"][:t].sum(), 1)
    row.update({f"eval/task{i}/landed": landed[i] for i in range(t)})
    row.update({f"eval/task{i}/episodes": episodes[i] for i in range(t)})
    row["eval/tasks"] = t
    ended = episodes[:t] > 0  # (T,)
    row["eval/worst_task_landed"] = landed[:t][ended].min() if ended.any() else 0.0
    row["eval/unseen/episodes"] = episodes[t]
    for name in endings.names():
        row[f"eval/unseen/{name}"] = per_task(name)[t]
    return {k: float(v) for k, v in row.items()}


def summarise(tasks, records, episodes: int) -> list[dict]:
    """Per-task rates and means of ``eval.py``'s episodes (``evaluation.evaluate``): from
    its rollout's records (numpy arrays (T, B): ``active``, ``done``, each ending's metric,
    ``time_to_land``, ``touchdown_offset``, ``reward`` and its terms ``reward/<name>``;
    ``ugv_motion`` (T, B, 2)),
    ``episodes`` consecutive columns per task of ``tasks``. Each ending's rate is
    ``<name>_pct`` (the success's ``success_pct``); the time limit's is the episodes that
    no termination ended."""
    out = []
    active = records["active"]  # (T, B)
    ended = records["done"] > 0
    for i, (v, w) in enumerate(tasks):
        sl = slice(i * episodes, (i + 1) * episodes)
        ended_so = {e.name: (records[e.name][:, sl].sum(0) > 0) if e.judge else ~ended[:, sl].any(0)
                    for e in endings.ENDINGS}  # name -> (episodes,) bool
        landed = ended_so["landed"]
        t_land = records["time_to_land"][:, sl].sum(0)
        offset = records["touchdown_offset"][:, sl].sum(0)
        act = active[:, sl]
        motion = records["ugv_motion"][:, sl]
        mean_active = lambda x: float((x * act).sum() / max(act.sum(), 1))
        out.append({
            "task": [float(v), float(w)],
            "episodes": episodes,
            **{e.pct_key: 100.0 * float(ended_so[e.name].mean()) for e in endings.ENDINGS},
            "time_to_land_s": float(t_land[landed].mean()) if landed.any() else None,
            "touchdown_offset_m": float(offset[landed].mean()) if landed.any() else None,
            "ugv_speed_mps": mean_active(motion[..., 0]),
            "ugv_turn_rate_radps": mean_active(motion[..., 1]),
            "episode_reward": float(records["reward"][:, sl].sum(0).mean()),
            "episode_reward_terms": {k[len("reward/"):]: float(v[:, sl].sum(0).mean())
                                     for k, v in records.items() if k.startswith("reward/")},
        })
    return out
