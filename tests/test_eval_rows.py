"""The evaluation's rows: the fewest environments that carry ``eval_episodes`` episodes of
each task, ``eval_episodes_per_row`` at a time."""

import dataclasses

import numpy as np
import pytest

from mjx_landing.task import endings, scores
from mjx_landing.training.config import PRESETS, eval_rows_per_task, num_eval_envs


@pytest.mark.parametrize("episodes, per_row, rows", [(96, 4, 24), (97, 4, 25), (1, 4, 1), (3, 1, 3), (5, 5, 1)])
def test_rows_per_task_are_the_fewest_that_carry_the_episodes(episodes, per_row, rows):
    cfg = dataclasses.replace(PRESETS["default"], eval_episodes=episodes, eval_episodes_per_row=per_row)
    assert eval_rows_per_task(cfg) == rows
    assert rows * per_row >= episodes > (rows - 1) * per_row  # one row fewer would not carry them
    assert num_eval_envs(cfg) == rows * (len(cfg.env.tasks) + 1)  # the training tasks and the unseen one


def test_worst_task_is_the_lowest_success_among_tasks_that_ended_an_episode():
    """An evaluation that ends early (one task can no longer pass) leaves tasks with no
    ended episode: they have no success yet, and must not show as a 0 % worst task."""
    episodes = np.array([4.0, 0.0, 2.0, 1.0])  # (K,): three training tasks, then the unseen one
    landed = np.array([3.0, 0.0, 2.0, 1.0])
    totals = {"episodes": episodes, "landed": landed, "length": 10 * episodes,
              "time_to_land": 5 * landed, "sum_reward": landed}
    totals.update({e.name: np.zeros(4) for e in endings.ENDINGS if e.name != "landed"})
    row = scores.evaluation_scores(totals, 3)
    assert row["eval/worst_task_landed"] == 0.75  # task 0's 3 of 4; task 1 ended none
    assert row["eval/task1/episodes"] == 0.0
    totals["landed"] = np.array([3.0, 0.0, 0.0, 1.0])  # task 2 ended its 2 episodes unlanded
    assert scores.evaluation_scores(totals, 3)["eval/worst_task_landed"] == 0.0
