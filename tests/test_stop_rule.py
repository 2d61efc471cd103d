"""The stop rule (``mjx_landing.training.stop_rule``) against simulated evaluations: binomial landing
counts, episodes ending a few at a time, verdicts taken as soon as they are certain.

The figures asserted here are the ones docs/training.md states ("The stop rule")."""

import numpy as np
import pytest

from mjx_landing.training import stop_rule
from mjx_landing.training.config import PRESETS, TrainConfig

TARGET = PRESETS["default"].target_success  # 0.95
EPISODES = PRESETS["default"].eval_episodes  # 96 a task
MARGIN = TrainConfig.target_margin  # 0.03 (the default preset's is 0)
TASKS = 9
RUNS = 2000


def simulate(success, rng, episodes=EPISODES, target=TARGET, margin=MARGIN, ending=8):
    """One evaluation: task i's episodes land with probability ``success[i]`` and end
    ``ending`` at a time in each task; returns (target reached, episodes ended per task
    when the outcome was certain)."""
    needed = stop_rule.landings_needed(target, episodes, margin)
    outcomes = rng.random((len(success), episodes)) < np.asarray(success)[:, None]  # (T, N)
    for ended in range(0, episodes + 1, ending):
        landed = outcomes[:, :ended].sum(1)
        verdicts = stop_rule.verdicts(landed, np.full(len(success), episodes - ended), needed)
        if stop_rule.decided(verdicts):
            return bool(np.all(verdicts == stop_rule.PASS)), ended
    raise AssertionError("the outcome is certain once every episode has ended")


def test_a_task_three_points_under_the_target_passes_at_most_one_evaluation_in_twenty():
    rng = np.random.default_rng(0)
    success = [0.92] + [1.0] * (TASKS - 1)
    passed = [simulate(success, rng)[0] for _ in range(RUNS)]
    assert np.mean(passed) <= stop_rule.FALSE_PASS, np.mean(passed)
    assert np.mean(passed) == pytest.approx(stop_rule.false_pass_rate(TARGET, EPISODES, MARGIN, 0.92), abs=0.015)


def test_a_policy_at_99_percent_is_declared_within_three_evaluations():
    rng = np.random.default_rng(1)
    within = []
    for _ in range(RUNS):
        evaluations = [simulate([0.99] * TASKS, rng)[0] for _ in range(3)]
        within.append(any(evaluations))
    assert np.mean(within) >= 0.95, np.mean(within)


def test_a_failing_task_ends_the_evaluation_long_before_its_last_episode():
    rng = np.random.default_rng(2)
    ended = [simulate([0.5] + [1.0] * (TASKS - 1), rng)[1] for _ in range(200)]
    # 4 failures of task 0 settle it, whatever the other tasks: about 8 of its 96 episodes
    assert np.median(ended) <= 16 and max(ended) < EPISODES


def test_the_thresholds_the_docs_state():
    assert stop_rule.landings_needed(0.95, 96, 0.03) == 93  # 3 failures allowed
    assert stop_rule.landings_needed(0.95, 128, 0.03) == 124
    assert stop_rule.false_pass_rate(0.95, 96, 0.03, 0.92) == pytest.approx(0.046, abs=5e-4)
    assert stop_rule.false_pass_rate(0.95, 128, 0.03, 0.92) == pytest.approx(0.021, abs=5e-4)
    # the plain "landed >= 95 %" on 64 episodes passed a 92 % task a quarter of the time
    assert stop_rule.landings_needed(0.95, 64, 0.03) == 63
    assert stop_rule.landings_needed(0.9, 64, 0.03) == 61
    assert stop_rule.landings_needed(0.0, 1, 0.03) == 0  # a target of 0: the first evaluation passes
    assert stop_rule.landings_needed(1.0, 96, 0.03) is None and stop_rule.fewest_episodes(1.0, 0.03) == 99
    # no margin: 95 of 96, so a task at the target passes <= 5 % and a 93 % one under 1 %
    assert stop_rule.landings_needed(0.95, 96, 0.0) == 95
    assert stop_rule.fewest_episodes(1.0, 0.0) is None  # no count of episodes shows 100 % without a margin
    assert stop_rule.false_pass_rate(0.95, 96, 0.0, 0.95) == pytest.approx(0.044, abs=5e-4)
    assert stop_rule.false_pass_rate(0.95, 96, 0.0, 0.93) == pytest.approx(0.008, abs=5e-4)


def test_no_margin_holds_a_task_at_the_target_to_one_evaluation_in_twenty():
    rng = np.random.default_rng(3)
    passed = [simulate([0.95] + [1.0] * (TASKS - 1), rng, margin=0.0)[0] for _ in range(RUNS)]
    assert np.mean(passed) <= stop_rule.FALSE_PASS, np.mean(passed)
    assert np.mean(passed) == pytest.approx(stop_rule.false_pass_rate(TARGET, EPISODES, 0.0, 0.95), abs=0.015)


def test_verdicts_pass_fail_and_wait():
    needed = 93
    landed = np.array([93, 92, 89, 90])
    remaining = np.array([3, 1, 3, 3])  # task 2: 89 + 3 < 93, out of reach
    np.testing.assert_array_equal(stop_rule.verdicts(landed, remaining, needed),
                                  [stop_rule.PASS, stop_rule.OPEN, stop_rule.FAIL, stop_rule.OPEN])


def test_an_evaluation_is_decided_by_every_pass_or_one_fail():
    P, F, W = stop_rule.PASS, stop_rule.FAIL, stop_rule.OPEN
    assert stop_rule.decided([P, P, P])  # the target is reached
    assert not stop_rule.decided([P, P, W])  # one task still undecided: go on
    assert not stop_rule.decided([W, W, W])
    assert stop_rule.decided([W, F, P])  # one failed: this evaluation cannot reach it


def test_a_streak_counts_passing_evaluations_in_a_row_and_a_failure_starts_it_again():
    P, F, W = stop_rule.PASS, stop_rule.FAIL, stop_rule.OPEN
    assert stop_rule.streak([P, P], 0, 1) == (1, True)  # one confirmation: the first pass ends the run
    assert stop_rule.streak([P, P], 0, 2) == (1, False)
    assert stop_rule.streak([P, P], 1, 2) == (2, True)
    assert stop_rule.streak([P, F], 1, 2) == (0, False)
    assert stop_rule.streak([P, W], 1, 2) == (0, False)  # an undecided task is not a pass


def test_two_fresh_passes_at_margin_0_03_hold_a_weak_task_as_no_margin_does_and_pass_a_good_policy():
    """docs/training.md's comparison: two evaluations in a row, each of its own episodes,
    at margin 0.03 let a 93 % task through about as rarely as one evaluation at margin 0,
    and pass a policy at 99 % on all 9 tasks ten times as often."""
    rng = np.random.default_rng(4)
    weak = [0.93] + [1.0] * (TASKS - 1)
    twice = [simulate(weak, rng, margin=0.03)[0] and simulate(weak, rng, margin=0.03)[0] for _ in range(RUNS)]
    once = stop_rule.false_pass_rate(TARGET, EPISODES, 0.0, 0.93)
    assert np.mean(twice) <= 2 * once and once == pytest.approx(0.0078, abs=5e-4)
    good = lambda margin: stop_rule.false_pass_rate(TARGET, EPISODES, margin, 0.99) ** TASKS
    assert good(0.03) ** 2 == pytest.approx(0.747, abs=5e-3) and good(0.0) == pytest.approx(0.076, abs=5e-3)
