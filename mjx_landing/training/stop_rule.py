"""When a run has reached its target: a per-task binomial test with a stated error rate.

``--target-success P`` asks for a policy that lands at least P of its episodes on every
training task. One evaluation sees N episodes of each task (``--eval-episodes``), so its
landing count is a binomial draw, and a task whose true success sits a little under P
passes a plain "landed >= P N" now and then: 64 episodes at P = 0.95 pass a 92 % task one
evaluation in four. The rule here is a one-sided test instead. A training task passes when
its landings reject "true success <= P - M" at level FALSE_PASS (M: ``--target-margin``): it
needs at least ``landings_needed(P, N, M)`` landings, the smallest count that a task of
success P - M reaches with probability <= FALSE_PASS. So, per evaluation and task, a policy
M or more under the target passes at most FALSE_PASS of the time (docs/training.md, "The
stop rule").

The counts come in while the evaluation runs, so each task's verdict is known as soon as
it is certain: PASS once it has landed ``needed`` episodes, FAIL once its landings plus
its episodes still to end cannot reach ``needed``. An evaluation ends as soon as its
outcome is certain (``decided``): every training task has passed, or one has failed, and
the run's next snapshot needs no more of this one. The unseen task is scored on the
episodes it ended by then and never waited on.

Each evaluation is a new chance for a policy just under the target to pass by luck, and a
run evaluates dozens of snapshots. ``--target-confirmations C`` asks for C passing
evaluations in a row of one snapshot (``streak``): the first on the evaluation's usual
episodes, each further one on start poses of its own (``ppo.begin_evaluation``'s
``draw``). A task the margin under the target then passes C independent evaluations with
probability <= FALSE_PASS ** C.
"""

import numpy as np
from scipy.special import bdtrc  # bdtrc(k, n, p) = P(X > k), X ~ Binomial(n, p)

FALSE_PASS = 0.05
"""Largest probability that one evaluation passes a task whose true success is the margin
under the target (less for tasks further under)."""

PASS, OPEN, FAIL = 1, 0, -1
"""A training task's verdict: reached, not yet certain, out of reach in this evaluation."""


def landings_needed(target: float, episodes: int, margin: float) -> int | None:
    """Fewest landings of ``episodes`` that pass ``target``; None when not even all of
    them do (``episodes`` too few to tell ``target`` from ``target - margin``). A target
    of 0 needs none: its first evaluation passes."""
    if target <= 0:
        return 0
    counts = np.arange(1, episodes + 1)  # (N,) candidate thresholds c
    tail = bdtrc(counts - 1, episodes, max(target - margin, 0.0))  # P(X >= c) at the margin
    passing = np.flatnonzero(tail <= FALSE_PASS)
    return int(counts[passing[0]]) if passing.size else None


def fewest_episodes(target: float, margin: float) -> int | None:
    """Fewest episodes per task for which ``landings_needed(target, ., margin)`` exists;
    None when no number does (a target of 1 without a margin)."""
    if target - margin >= 1:
        return None
    episodes = 1
    while landings_needed(target, episodes, margin) is None:
        episodes += 1
    return episodes


def false_pass_rate(target: float, episodes: int, margin: float, true_success: float) -> float:
    """Probability that one evaluation passes a task of ``true_success``."""
    needed = landings_needed(target, episodes, margin)
    if needed is None:
        return 0.0
    return 1.0 if needed == 0 else float(bdtrc(needed - 1, episodes, true_success))


def verdicts(landed, remaining, needed: int) -> np.ndarray:
    """PASS / OPEN / FAIL (K,) of tasks with ``landed`` (K,) landings so far and
    ``remaining`` (K,) episodes still to end, against ``needed`` landings."""
    landed, remaining = np.asarray(landed), np.asarray(remaining)
    return np.where(landed >= needed, PASS, np.where(landed + remaining < needed, FAIL, OPEN))


def decided(verdicts) -> bool:
    """Whether ``verdicts`` (T,) settle the evaluation: all PASS (the target is reached) or
    any FAIL (it cannot be, in this evaluation)."""
    verdicts = np.asarray(verdicts)
    return bool(np.all(verdicts == PASS) or np.any(verdicts == FAIL))


def streak(verdicts, passes: int, confirmations: int) -> tuple[int, bool]:
    """After a finished evaluation with ``verdicts`` (T,), following ``passes`` passing
    evaluations in a row: (passing evaluations in a row now, whether the run has reached
    its target: ``confirmations`` of them)."""
    passes = passes + 1 if np.all(np.asarray(verdicts) == PASS) else 0
    return passes, passes >= confirmations


def describe(target: float, episodes: int, margin: float, confirmations: int = 1) -> str:
    """The rule in words, for the run's first line."""
    needed = landings_needed(target, episodes, margin)
    times = "" if confirmations == 1 else f" in {confirmations} evaluations in a row"
    return (f"stopping once every training task lands >= {needed} of its {episodes} evaluation "
            f"episodes{times} (target {100 * target:g} %; a task at {100 * max(target - margin, 0):g} % "
            f"passes an evaluation with probability <= {100 * FALSE_PASS:g} %)")
